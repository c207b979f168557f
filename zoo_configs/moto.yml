# rl-zoo hyperparameters of MOTO (sb3_policysearch): python -m sb3_policysearch.train --algo moto --env ENV
# Library defaults otherwise; the policy's horizon is the env's time limit. Results: docs/moto.md.
LinearQuadratic-v0:
  n_envs: 5
  n_timesteps: !!float 5e4
  policy: TimeVaryingLinearGaussianPolicy
  n_episodes: 50
  epsilon: 0.2
  entropy_loss: 0.01
