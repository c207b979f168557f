# rl-zoo hyperparameters of REPS (sb3_policysearch): python -m sb3_policysearch.train --algo reps --env ENV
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
# the contextual via-point task: the goal (desired_goal) is the context, the mean M phi(c) over a 3-basis DMP per
# joint with quadratic features (the joint goals are a nonlinear function of the Cartesian goal);
# benchmarks/contextual_via_point.py
ContextualViaPointReaching-v0:
  n_envs: 4
  n_timesteps: !!float 3e6
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=3)"
  sigma: 0.5
  context: desired_goal
  context_features: quadratic
