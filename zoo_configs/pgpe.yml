# rl-zoo hyperparameters of PGPE (sb3_policysearch): python -m sb3_policysearch.train --algo pgpe --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations: the running normalisation (the library default) likely drifts as the policy nears the top,
# and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md); sigma 0.5 (the
# library default): every seed swings up (-200, -296, -230), where from 1.0 seed 1 ended at -857 (-106 and -169)
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  normalize_obs: false
# 1e6 steps: at 3e5 (300 episodes) the search had not left Swimmer's ~250-300 plateau on every seed
Swimmer-v5:
  n_envs: 8
  n_timesteps: !!float 1e6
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
