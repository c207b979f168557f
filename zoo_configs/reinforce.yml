# rl-zoo hyperparameters of REINFORCE (sb3_policysearch): python -m sb3_policysearch.train --algo reinforce --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
Pendulum-v1:
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_episodes: 10
  gamma: 0.9
# gamma 0.999: at 0.99 a 300-step episode's discounted return is 95% of a 1000-step one's, so the gradient
# stops pushing at a few hundred steps (260 at 5e4); gamma and learning rate from -optimize (8 trials at 2e5)
InvertedPendulum-v5:
  n_envs: 1
  n_timesteps: !!float 2e5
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
