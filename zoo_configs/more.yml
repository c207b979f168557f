# rl-zoo hyperparameters of MORE (sb3_policysearch): python -m sb3_policysearch.train --algo more --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations and sigma 1.0: the running normalisation (the library default) likely drifts as the policy nears
# the top, and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md)
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  sigma: 1.0
  normalize_obs: false
# 1e6 steps from sigma 0.1: at 3e5 (19 generations of 16) and MORE's 0.5 CAS-MORE stopped at 191-309
Swimmer-v5:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: LinearPolicy
  sigma: 0.1
# CAS-MORE (the default) with a smaller start and 3x the old budget, as the other episodic entries (at MORE's
# sigma 0.5 a linear policy saturates Reacher's torques: the entropy rule diverged to -108, CAS-MORE -25)
Reacher-v5:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: LinearPolicy
  sigma: 0.05
FetchReachDense-v4:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: GoalErrorPolicy
# the lecture's via-point task with a 3-basis DMP per joint (20 parameters; docs/movement_primitives.md): the full
# quadratic model (231 coefficients; 496 with 5 basis functions) over-fits its pool (out-of-sample R^2 < 0, the
# mean wanders 10-30 cm away); the diagonal model with a cross-validated ridge predicts, and a larger entropy
# step converges within the budget (the entropy rule: this entry was measured with it, before CAS-MORE became the
# default)
ViaPointReaching-v0:
  n_envs: 4
  n_timesteps: !!float 3e5
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=3)"
  sigma: 0.5
  model: diagonal
  ridge: null
  variant: entropy
  entropy_loss: 0.3
# contextual MORE on the contextual via-point task (goal as context, quadratic features); library defaults
# otherwise (its full model works here: 0.96-1.00 success at 30k episodes); benchmarks/contextual_via_point.py
ContextualViaPointReaching-v0:
  n_envs: 4
  n_timesteps: !!float 3e6
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=3)"
  sigma: 0.5
  context: desired_goal
  context_features: quadratic
