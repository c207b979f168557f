# rl-zoo hyperparameters of GPOMDP (sb3_policysearch): python -m sb3_policysearch.train --algo gpomdp --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
Pendulum-v1:
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.9
# REINFORCE's entry: gamma 0.999 (at 0.99 a 300-step episode is worth 95% of a 1000-step one) and its learning
# rate; 1e5 steps (1000 on every seed: benchmarks/results/zoo_configs.md). Before the absorbing-state fix of the
# baseline the alive-only baseline cancelled this task's gradient (48-566 at 5e4 with gamma 0.99)
InvertedPendulum-v5:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.999
  learning_rate: !!float 1.36e-3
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
