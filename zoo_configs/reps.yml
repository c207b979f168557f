# rl-zoo hyperparameters of REPS (sb3_policysearch): python -m sb3_policysearch.train --algo reps --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations and sigma 1.0: the running normalisation (the library default) likely drifts as the policy nears
# the top, and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md);
# REPS 2e6: at 1e6 two of three seeds stayed at -556 and -1147
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  sigma: 1.0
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
# robosuite Lift and Door (Panda, OSC_POSE): contextual REPS over a Cartesian DMP on robot0_eef_pos (observation
# 35:38, OSC's 0.05 m delta units, the orientation held) with the gripper as an open-loop degree of freedom,
# started from one scripted demonstration (keyframes: offsets from the start, the gripper from open = -1) made
# for the mean object placement; the context is the object's offset from the gripper in the first observation
# (Lift: gripper_to_cube_pos, 57:60; Door: door_to_eef_pos and handle_to_eef_pos, 57:63). docs/manipulation.md
robosuite/Lift-Panda-v0:
  n_envs: 4
  n_timesteps: !!float 3e5
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=4, position_indices=[35, 36, 37], action_indices=[0, 1, 2], tracking='delta',
    action_scale=0.05, open_loop_actions=[6], open_loop_start=-1.0, keyframes=[[0, 0, 0, 0, 0],
    [120, 0.11, 0, -0.10, 0], [200, 0.11, 0, -0.185, 0], [240, 0.11, 0, -0.185, 2], [330, 0.11, 0, -0.03, 2],
    [500, 0.11, 0, -0.03, 2]])"
  sigma: 0.02
  population_size: 24
  context: [57, 58, 59]
robosuite/Door-Panda-v0:
  n_envs: 4
  n_timesteps: !!float 3e5
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=10, position_indices=[35, 36, 37], action_indices=[0, 1, 2], tracking='delta',
    action_scale=0.05, open_loop_actions=[6], open_loop_start=-1.0, keyframes=[[0, 0, 0, 0, 0],
    [100, 0.05, -0.245, 0.12, 0], [160, 0.05, -0.245, 0.06, 0], [200, 0.05, -0.245, 0.06, 2],
    [260, 0.05, -0.245, 0.0, 2], [420, 0.05, -0.025, -0.04, 2], [500, 0.05, -0.025, -0.04, 2]])"
  sigma: 0.02
  population_size: 24
  context: [57, 58, 59, 60, 61, 62]
