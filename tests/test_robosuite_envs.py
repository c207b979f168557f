"""robosuite tasks as Gymnasium envs (``sb3_policysearch.envs.robosuite_tasks``): the checkers, the episode end,
seeding, the success flag, rendering, image observations, and a small learning run with each engine."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("robosuite")

from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_policysearch  # noqa: F401  (registers the ids)
from sb3_policysearch.envs import ROBOSUITE_TASKS, robosuite_env_id

LIFT = robosuite_env_id("Lift")


def test_ids_are_registered_without_importing_robosuite():
    code = (
        "import sys, gymnasium as gym, sb3_policysearch\n"
        "from sb3_policysearch.envs import ROBOSUITE_TASKS\n"
        "assert 'robosuite' not in sys.modules\n"
        "assert all(f'robosuite/{t}-Panda-v0' in gym.registry for t in ROBOSUITE_TASKS)\n"
        "assert {'Lift', 'Door', 'Stack', 'PickPlaceCan', 'NutAssemblyRound', 'Wipe'} <= set(ROBOSUITE_TASKS)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("task", ROBOSUITE_TASKS)
def test_every_id_passes_gymnasiums_and_sb3s_checkers(task):
    env = gym.make(robosuite_env_id(task), horizon=10)
    try:
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env, warn=False)
        assert env.observation_space.dtype == np.float32
        obs, _ = env.reset(seed=0)
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    finally:
        env.close()


def test_horizon_is_a_truncation_and_stepping_past_it_is_refused():
    env = gym.make(LIFT, horizon=5)
    env.reset(seed=0)
    ends = [env.step(env.action_space.sample())[2:4] for _ in range(5)]
    assert ends == [(False, False)] * 4 + [(False, True)]
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(env.action_space.sample())
    env.reset()
    assert env.step(env.action_space.sample())[2:4] == (False, False)
    env.close()


def test_a_task_end_is_a_termination():
    """Wipe ends early on a collision, a joint limit or a wiped table: robosuite's done inside the horizon."""
    env = gym.make(robosuite_env_id("Wipe"), horizon=50)
    env.reset(seed=0)
    inner = env.unwrapped.robosuite_env
    assert inner.early_terminations
    calls = iter([False, False, True])
    inner._check_terminated = lambda: next(calls)
    ends = [env.step(np.zeros(env.action_space.shape, np.float32))[2:4] for _ in range(3)]
    assert ends == [(False, False), (False, False), (True, False)]
    env.close()


def _first_obs_and_steps(env: gym.Env, seed: int, n: int = 5) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    seen = [obs]
    for _ in range(n):
        seen.append(env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))[0])
    return np.stack(seen)


def test_seeding_repeats_and_differs_and_leaves_numpys_global_generator_alone():
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    env = gym.make(LIFT, horizon=500)
    first = _first_obs_and_steps(env, seed=7)
    for _ in range(30):  # well into an episode, then the same seed again
        env.step(env.action_space.sample())
    again = _first_obs_and_steps(env, seed=7)
    other = _first_obs_and_steps(env, seed=8)
    fresh = gym.make(LIFT, horizon=500)
    from_fresh = _first_obs_and_steps(fresh, seed=7)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, from_fresh)
    assert np.abs(first[0] - other[0]).max() > 1e-3  # another cube placement and joint noise
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    other_model = gym.make(LIFT, horizon=500, model_seed=1)  # another cube size: another height of its centre
    assert np.abs(_first_obs_and_steps(other_model, seed=7)[0] - first[0]).max() > 1e-4
    rebuilt = gym.make(LIFT, horizon=500, hard_reset=True)  # the model rebuilt on each reset, from the seed
    np.testing.assert_array_equal(_first_obs_and_steps(rebuilt, seed=7), _first_obs_and_steps(rebuilt, seed=7))
    for e in (env, fresh, other_model, rebuilt):
        e.close()


def test_is_success_is_the_tasks_own_check_at_every_step():
    env = gym.make(LIFT, horizon=50)
    _, info = env.reset(seed=0)
    assert info["is_success"] is False
    inner = env.unwrapped.robosuite_env
    for _ in range(3):
        *_, info = env.step(env.action_space.sample())
        assert info["is_success"] is bool(inner._check_success()) is False
    # lift the cube 20 cm above the table: the task's check (cube over the table + 4 cm) holds after a step
    joint = inner.cube.joints[0]
    qpos = inner.sim.data.get_joint_qpos(joint).copy()
    qpos[2] += 0.2
    inner.sim.data.set_joint_qpos(joint, qpos)
    inner.sim.forward()
    *_, info = env.step(np.zeros(7, np.float32))
    assert info["is_success"] is True
    env.close()


def test_door_success_follows_the_hinge():
    env = gym.make(robosuite_env_id("Door"), horizon=50)
    env.reset(seed=0)
    inner = env.unwrapped.robosuite_env
    assert env.step(np.zeros(7, np.float32))[4]["is_success"] is False
    inner.sim.data.qpos[inner.hinge_qpos_addr] = 0.6
    inner.sim.forward()
    assert env.step(np.zeros(7, np.float32))[4]["is_success"] is True
    env.close()


def test_headless_rgb_array_render_is_right_side_up():
    env = gym.make(LIFT, horizon=10, render_mode="rgb_array", render_width=64, render_height=48)
    assert env.metadata["render_fps"] == 20 and "rgb_array" in env.metadata["render_modes"]
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8 and image.std() > 5
    inner = env.unwrapped.robosuite_env
    raw = inner.sim.render(camera_name="frontview", width=64, height=48)  # OpenGL rows: bottom first
    np.testing.assert_array_equal(image, raw[::-1])
    gym_check_env(env.unwrapped)  # with the render check
    env.close()


def test_image_observations():
    env = gym.make(LIFT, horizon=10, use_camera_obs=True, camera_heights=32, camera_widths=40)
    assert set(env.observation_space.spaces) == {"agentview_image", "state"}
    assert env.observation_space["agentview_image"].shape == (32, 40, 3)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs["agentview_image"].std() > 5
    sb3_check_env(env, warn=False)
    env.close()
    state_only = gym.make(LIFT, horizon=10, use_camera_obs=True, obs_keys=["object-state"])
    (camera,) = [o for k, o in state_only.unwrapped.robosuite_env._observables.items() if k.endswith("_image")]
    assert not camera.is_enabled()  # not rendered at every step for nothing
    state_only.close()
    only_image = gym.make(LIFT, horizon=10, use_camera_obs=True, obs_keys=["agentview_image"])
    assert only_image.observation_space.shape == (84, 84, 3)  # a single image: CnnPolicy
    sb3_check_env(only_image, warn=False)
    only_image.close()


def test_image_observations_train_with_multi_input_and_cnn_policies():
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policysearch import TRPO

    for policy, keys in (("MultiInputPolicy", None), ("CnnPolicy", ["agentview_image"])):
        env = make_vec_env(LIFT, n_envs=1, seed=0, env_kwargs=dict(horizon=8, use_camera_obs=True, obs_keys=keys))
        model = TRPO(policy, env, n_steps=16, batch_size=16, n_critic_updates=1, seed=0)
        before = [p.detach().clone() for p in model.policy.parameters()]
        model.learn(16)
        assert model.num_timesteps == 16
        assert any(not np.array_equal(a, b.detach()) for a, b in zip(before, model.policy.parameters(), strict=True))
        env.close()


def test_controller_and_kwargs_pass_through():
    env = gym.make(LIFT, horizon=10, controller="JOINT_POSITION", control_freq=10, reward_shaping=False)
    inner = env.unwrapped.robosuite_env
    assert env.action_space.shape == (8,)  # seven joint position deltas and the gripper
    assert type(inner.robots[0].part_controllers["right"]).__name__ == "JointPositionController"
    assert inner.control_freq == 10 and not inner.reward_shaping and env.metadata["render_fps"] == 10
    assert env.unwrapped.horizon == inner.horizon == 10
    env.close()
    old_style = gym.make(LIFT, horizon=10, controller={"type": "OSC_POSITION", "kp": 100})  # robosuite 1.4's form
    arm = old_style.unwrapped.robosuite_env.robots[0].part_controllers["right"]
    assert old_style.action_space.shape == (4,) and type(arm).__name__ == "OperationalSpaceController"
    assert np.all(arm.kp == 100)
    old_style.close()
    sawyer = gym.make(LIFT, horizon=10, robots="Sawyer")
    assert sawyer.unwrapped.robosuite_env.robots[0].name == "Sawyer"
    sawyer.close()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"render_mode": "depth_array"}, "rgb_array"),
        ({"controller": "JOINT_VELOCITY"}, "could not build"),  # robosuite 1.5.2's own controller fails
        ({"robots": ["Panda", "Panda"]}, "one single-arm robot"),
        ({"horizon": 0}, "horizon"),
        ({"controller": "NOT_A_CONTROLLER"}, "unknown robosuite controller"),
        ({"obs_keys": ["no_such_key"]}, "not among"),
        ({"ignore_done": False}, "set by RobosuiteEnv"),
        ({"reward_scal": 1.0}, "takes no argument reward_scal"),
        ({"robots": "Pandaa"}, "unknown robosuite robot"),
        ({"obs_keys": []}, "obs_keys is empty"),
        ({"obs_keys": ["agentview_image"]}, "need use_camera_obs=True"),
        ({"control_freq": "20"}, "control_freq"),
        ({"use_camera_obs": True, "camera_heights": 0}, "camera_heights"),
        ({"use_camera_obs": True, "camera_names": ["agentview", "agentview"]}, "repeated cameras"),
        ({"controller": {"kp": 150}}, "'body_parts'"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(LIFT, **kwargs)


def test_bad_actions_are_named():
    env = gym.make(LIFT, horizon=10)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.zeros(7, complex))
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        env.step([[1.0, 2.0], [3.0]])
    assert env.step([0.0] * 7)[3] is False  # a list of numbers is an action
    env.close()


def test_unknown_and_two_arm_tasks_are_named():
    from sb3_policysearch.envs import RobosuiteEnv

    for task in ("NotATask", "TwoArmLift"):
        with pytest.raises(ValueError, match="single-arm tasks"):
            RobosuiteEnv(task)


def test_a_closed_env_says_so():
    env = gym.make(LIFT, horizon=10)
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


@pytest.mark.parametrize(("algo", "steps", "threshold"), [("cmaes", 2400, 1.0), ("trpo", 2400, 0.6)])
def test_both_engines_learn_to_reach_the_cube(algo, steps, threshold):
    """Lift with horizon 20 and the gripper-to-cube vector as the observation: the shaped reward's reaching
    term. The untrained (zero-mean) policy gets 0.19; a learning update must reach ``threshold`` (measured:
    CMA-ES 4.6, TRPO 1.4; a search or gradient pointing the wrong way stays below
    0.19)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_policysearch import CMAES, TRPO

    kwargs = dict(horizon=20, obs_keys=["gripper_to_cube_pos"])
    if algo == "cmaes":
        env = make_vec_env(LIFT, n_envs=4, seed=0, env_kwargs=kwargs)
        model = CMAES("LinearPolicy", env, population_size=8, sigma=0.5, seed=0)
    else:
        env = make_vec_env(LIFT, n_envs=1, seed=0, env_kwargs=kwargs)
        model = TRPO("MlpPolicy", env, n_steps=200, batch_size=100, gamma=0.9, seed=0)
    eval_env = make_vec_env(LIFT, n_envs=1, seed=100, env_kwargs=kwargs)
    before = evaluate_policy(model, eval_env, n_eval_episodes=5)[0]
    model.learn(steps)
    after = evaluate_policy(model, eval_env, n_eval_episodes=5)[0]
    assert before < 0.3 and after > threshold, (before, after)


@pytest.mark.parametrize(
    ("algo", "params"), [("trpo", ["n_steps:32", "batch_size:32"]), ("cmaes", ["population_size:8"])]
)
def test_zoo_command_lines_train_enjoy_and_record_a_robosuite_task(algo, params, tmp_path, capsys):
    """The shipped zoo entry through ``train``, then ``enjoy`` (success rate shown) and ``record_video``."""
    from sb3_policysearch.enjoy import main as enjoy
    from sb3_policysearch.train import main as train

    logs, short = tmp_path / "logs", ["--env-kwargs", "horizon:16"]
    train(
        ["--algo", algo, "--env", LIFT, "-n", "128", "-f", str(logs), "--eval-freq", "-1", *short, "-params", *params]
    )
    run = logs / algo / "robosuite-Lift-Panda-v0_1"
    assert (run / "robosuite-Lift-Panda-v0.zip").is_file()
    capsys.readouterr()
    enjoy(["--algo", algo, "--env", LIFT, "-f", str(logs), "--no-render", "-n", "32", *short])
    out = capsys.readouterr().out
    assert "Success rate: 0.00%" in out and "Mean episode length: 16.00" in out
    if algo == "trpo":
        pytest.importorskip("moviepy")
        from sb3_policysearch.record_video import main as record

        record(["--algo", algo, "--env", LIFT, "-f", str(logs), "-n", "20", *short, "-o", str(tmp_path / "video")])
        (video,) = (tmp_path / "video").glob("*.mp4")
        assert video.stat().st_size > 5000
