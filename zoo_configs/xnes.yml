# rl-zoo hyperparameters of XNES (sb3_policysearch): python -m sb3_policysearch.train --algo xnes --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations: the running normalisation (the library default) likely drifts as the policy nears the top,
# and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md); two episodes per
# candidate, so that a generation does not rank every candidate on a single start state (from sigma 1.0, seed 1
# stayed at -818 with one); sigma 0.5 (the library default): from 1.0, seed 2 ended at -492
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  normalize_obs: false
  n_episodes: 2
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
