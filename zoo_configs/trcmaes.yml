# rl-zoo hyperparameters of TRCMAES (sb3_policysearch): python -m sb3_policysearch.train --algo trcmaes --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations and sigma 1.0: the running normalisation (the library default) likely drifts as the policy nears
# the top, and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md)
# a population of 48 (the default is 15 for these 41 weights) and 2e6 steps: -277 on one seed at 15 and 1e6; 48 at
# 1e6 ended at -125, -247 and -254 (docs/zoo.md)
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  sigma: 1.0
  normalize_obs: false
  population_size: 48
Swimmer-v5:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: LinearPolicy
# a smaller start than the library's sigma 0.1 and 3x the old budget (at 0.1 and 1e5 the medians were -9.5 to
# -17.9): benchmarks/results/zoo_configs.md
Reacher-v5:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: LinearPolicy
  sigma: 0.05
FetchReachDense-v4:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: GoalErrorPolicy
