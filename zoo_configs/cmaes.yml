# rl-zoo hyperparameters of CMAES (sb3_policysearch): python -m sb3_policysearch.train --algo cmaes --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  sigma: 0.5
Swimmer-v5:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: LinearPolicy
Reacher-v5:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: LinearPolicy
FetchReachDense-v4:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: GoalErrorPolicy
# robosuite's benchmark setting (Panda, OSC_POSE, horizon 500, control_freq 20, shaped reward): docs/manipulation.md
robosuite/Lift-Panda-v0: &robosuite
  n_envs: 8
  n_timesteps: !!float 5e5
  policy: LinearPolicy
robosuite/Door-Panda-v0: *robosuite
