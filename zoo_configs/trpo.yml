# rl-zoo hyperparameters of TRPO (sb3_policysearch): python -m sb3_policysearch.train --algo trpo --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
Pendulum-v1:
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_steps: 1024
  gamma: 0.9
  gae_lambda: 0.95
InvertedPendulum-v5:
  n_envs: 1
  n_timesteps: !!float 5e4
  policy: MlpPolicy
  n_steps: 1024
  gamma: 0.99
  gae_lambda: 0.95
Reacher-v5:
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_steps: 2048
  gamma: 0.99
  gae_lambda: 0.95
Swimmer-v5:
  n_envs: 1
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_steps: 2048
  gamma: 0.9999
  gae_lambda: 0.95
# robosuite's benchmark setting (Panda, OSC_POSE, horizon 500, control_freq 20, shaped reward): docs/manipulation.md
robosuite/Lift-Panda-v0: &robosuite
  n_envs: 1
  n_timesteps: !!float 5e5
  policy: MlpPolicy
  normalize: true
  n_steps: 2048
  batch_size: 128
  gamma: 0.99
  gae_lambda: 0.95
  n_critic_updates: 20
robosuite/Door-Panda-v0: *robosuite
