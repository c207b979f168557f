# rl-zoo hyperparameters of GPOMDP (sb3_policysearch): python -m sb3_policysearch.train --algo gpomdp --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
Pendulum-v1:
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.9
InvertedPendulum-v5:
  n_envs: 1
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.99
Reacher-v5:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.99
Swimmer-v5:
  n_envs: 1
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.9999
