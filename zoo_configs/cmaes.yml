# rl-zoo hyperparameters of CMAES (sb3_policysearch): python -m sb3_policysearch.train --algo cmaes --env ENV
# Library defaults otherwise; results of every entry: docs/zoo.md (benchmarks/zoo_configs.py).
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e4
  policy: LinearPolicy
# raw observations and sigma 1.0: the running normalisation (the library default) likely drifts as the policy nears
# the top, and the medians were -268 to -966 with it (benchmarks/results/zoo_configs.md, docs/zoo.md); two
# episodes per candidate, so that a generation does not rank every candidate on a single start state: with one,
# seeds 3-5 (outside the table) gave -153, -571 and -625; with two, -212, -170 and -213
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[8])"
  sigma: 1.0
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
# robosuite's benchmark setting (Panda, OSC_POSE, horizon 500, control_freq 20, shaped reward): docs/manipulation.md
# sigma: each action of the linear policy sums 61 normalised inputs, so its exploration std is ~8 sigma; the
# default 0.5 saturates the [-1, 1] controller inputs (measured: eval return 7.9 at 180k steps on Lift)
robosuite/Lift-Panda-v0: &robosuite
  n_envs: 8
  n_timesteps: !!float 5e5
  policy: LinearPolicy
  sigma: 0.05
robosuite/Door-Panda-v0: *robosuite
# the lecture's via-point task with a 3-basis DMP per joint (20 parameters; docs/movement_primitives.md)
ViaPointReaching-v0:
  n_envs: 4
  n_timesteps: !!float 3e5
  policy: DMPPolicy
  policy_kwargs: "dict(n_basis=3)"
  sigma: 0.5
