"""robosuite manipulation tasks as Gymnasium envs: ``gym.make("robosuite/Lift-Panda-v0")``.

The ids are registered when ``sb3_policysearch`` is imported; robosuite itself is imported only when an env is
made. Compared with robosuite's own ``GymWrapper``, :class:`RobosuiteEnv`

- reports the horizon as a truncation (``truncated=True``) and a real task end (Wipe's early terminations) as a
  termination;
- returns float32 observations of the declared space, has ``metadata`` and a headless ``rgb_array`` render;
- seeds robosuite's own generator on ``reset(seed=s)`` (same seed, same initial state, in this env or a fresh
  copy: the model's own random draws come from ``model_seed``) and never touches numpy's global generator;
- reports the task's own success check as ``info["is_success"]`` at every step, which SB3's
  ``rollout/success_rate`` and ``EvalCallback`` read;
- resets softly (``hard_reset=False``: ~2 ms instead of ~0.2 s) and builds no renderer unless one is asked for;
- offers image observations: a Dict of camera images and the concatenated state for ``MultiInputPolicy``, or a
  single image for ``CnnPolicy``;
- keeps robosuite's import-time warnings (private macro file, mink IK, robosuite_models) and its INFO messages
  out of the user's output.

robosuite compiles a few numba functions on the first step in a new cache directory (about 10 s once per
install; numba keeps the result next to robosuite's sources, or in ``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import contextlib
import inspect
import logging
from collections.abc import Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "ROBOSUITE_ROBOTS",
    "ROBOSUITE_TASKS",
    "RobosuiteEnv",
    "register_robosuite_envs",
    "robosuite_env_id",
]

#: robosuite's single-arm manipulation tasks that get a Gymnasium id
ROBOSUITE_TASKS: tuple[str, ...] = (
    "Lift",
    "Stack",
    "NutAssembly",
    "NutAssemblySingle",
    "NutAssemblySquare",
    "NutAssemblyRound",
    "PickPlace",
    "PickPlaceSingle",
    "PickPlaceMilk",
    "PickPlaceBread",
    "PickPlaceCereal",
    "PickPlaceCan",
    "Door",
    "Wipe",
    "ToolHang",
)
#: robots with a registered id (any other single-arm robot of robosuite through ``gym.make(..., robots=...)``)
ROBOSUITE_ROBOTS: tuple[str, ...] = ("Panda",)

_LOGGER_NAME = "robosuite_logs"  # robosuite's DefaultLogger


def robosuite_env_id(task: str, robot: str = "Panda") -> str:
    """The Gymnasium id of a robosuite task, ``robosuite/<Task>-<Robot>-v0``.

    :param task: a robosuite task name such as ``"Lift"``.
    :param robot: a robosuite robot name.
    :return: the id.
    """
    return f"robosuite/{task}-{robot}-v0"


def register_robosuite_envs() -> None:
    """Register ``robosuite/<Task>-Panda-v0`` for every task of :data:`ROBOSUITE_TASKS` (no robosuite import).

    The ids have no Gymnasium ``TimeLimit``: the env truncates at its own ``horizon`` (a ``gym.make`` kwarg).
    """
    for task in ROBOSUITE_TASKS:
        for robot in ROBOSUITE_ROBOTS:
            env_id = robosuite_env_id(task, robot)
            if env_id not in gym.registry:
                gym.register(
                    id=env_id,
                    entry_point="sb3_policysearch.envs.robosuite_tasks:RobosuiteEnv",
                    kwargs={"task": task, "robots": robot},
                )


class _BelowLevel(logging.Filter):
    """Drops the records of a logger below a level."""

    def __init__(self, level: int):
        super().__init__()
        self.level = level

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= self.level


@contextlib.contextmanager
def _quiet_robosuite(level: int) -> Iterator[None]:
    """Keep robosuite's log records below ``level`` out of the output while the block runs.

    :param level: the lowest level that still shows (``logging.ERROR`` around the import, whose warnings are
        about optional pieces these envs do not use; ``logging.WARNING`` around ``make``, whose INFO lines name
        the controller file read).
    """
    logger = logging.getLogger(_LOGGER_NAME)
    quiet = _BelowLevel(level)
    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


def _import_robosuite() -> Any:
    """Import robosuite without its import-time warnings.

    :return: the ``robosuite`` module.
    :raises ImportError: naming the extra to install when robosuite is missing.
    """
    try:
        with _quiet_robosuite(logging.ERROR):
            import robosuite
    except ImportError as exc:
        raise ImportError("the robosuite envs need robosuite: pip install 'sb3-policysearch[robotics]'") from exc
    return robosuite


def _controller_config(suite: Any, controller: str | dict[str, Any] | None, robot: str) -> dict[str, Any]:
    """robosuite's composite controller config for ``controller``.

    :param suite: the robosuite module.
    :param controller: None (the robot's default: OSC_POSE arm and gripper for Panda), an arm controller
        name (``"OSC_POSE"``, ``"OSC_POSITION"``, ``"JOINT_VELOCITY"``, ``"JOINT_POSITION"``, ``"JOINT_TORQUE"``,
        ``"IK_POSE"``) or one arm controller's config dict (robosuite 1.4's form, with ``"type"``): the robot's
        default with each arm's controller replaced; a composite controller name (``"BASIC"``...), a path to a
        robosuite controller ``.json`` file, or a full composite config dict (with ``"body_parts"``).
    :param robot: the robot name.
    :return: the config dict for ``suite.make(controller_configs=...)``.
    :raises ValueError: for a name robosuite does not know.
    """
    if isinstance(controller, dict):
        if "body_parts" in controller:
            return controller
        if controller.get("type") not in suite.ALL_PART_CONTROLLERS:
            raise ValueError(
                "a controller dict is robosuite's composite config (with 'body_parts') or one arm controller's "
                f"config (with 'type' one of {', '.join(suite.ALL_PART_CONTROLLERS)}); got keys {sorted(controller)}"
            )
    if controller is None:
        with _quiet_robosuite(logging.WARNING):
            return dict(suite.load_composite_controller_config(controller=None, robot=robot))
    if not isinstance(controller, (str, dict)):
        raise ValueError(f"controller must be a name, a .json path or a config dict, got {type(controller).__name__}")
    if isinstance(controller, dict) or controller in suite.ALL_PART_CONTROLLERS:
        with _quiet_robosuite(logging.WARNING):
            config = dict(suite.load_composite_controller_config(controller=None, robot=robot))
            default = suite.load_part_controller_config(
                default_controller=controller["type"] if isinstance(controller, dict) else controller
            )
        arm = {**default, **controller} if isinstance(controller, dict) else default  # a dict overrides defaults
        body_parts = {}
        for name, part in config["body_parts"].items():
            if name in ("right", "left"):  # the arms; a gripper config rides on its arm
                part = {**arm, **({"gripper": part["gripper"]} if "gripper" in part else {})}
            body_parts[name] = part
        return {**config, "body_parts": body_parts}
    if controller in suite.ALL_COMPOSITE_CONTROLLERS or controller.endswith(".json"):
        with _quiet_robosuite(logging.WARNING):
            return dict(suite.load_composite_controller_config(controller=controller, robot=robot))
    raise ValueError(
        f"unknown robosuite controller {controller!r}: use an arm controller "
        f"({', '.join(suite.ALL_PART_CONTROLLERS)}), a composite one ({', '.join(suite.ALL_COMPOSITE_CONTROLLERS)}), "
        "a .json path, or a config dict"
    )


class RobosuiteEnv(gym.Env[Any, np.ndarray]):
    """A single-arm robosuite task as a Gymnasium env (see the module docstring for what it fixes).

    :param task: a single-arm robosuite task (``"Lift"``, ``"Door"``, ...; robosuite's ``ALL_ENVIRONMENTS`` but
        the ``TwoArm`` ones).
    :param robots: the robot (``"Panda"``, ``"Sawyer"``, ...), by name.
    :param controller: None (the robot's own: OSC_POSE for Panda, as in robosuite's benchmark), an arm
        controller name (``"OSC_POSE"``, ``"JOINT_POSITION"``...), a composite controller name, a ``.json`` path
        or a config dict.
    :param horizon: steps per episode; the last one is a truncation.
    :param control_freq: policy steps per second of simulated time.
    :param reward_shaping: robosuite's dense reward (True) or its sparse success reward.
    :param obs_keys: the robosuite observation entries to return, in order (default:
        ``robot0_proprio-state`` and ``object-state``, plus ``<camera>_image`` for each camera with
        ``use_camera_obs``). Vector entries are concatenated into one float32 vector; with image entries the
        observation is a Dict of the images and ``"state"`` (the concatenated vectors), or the image alone.
    :param use_camera_obs: render camera images into the observation.
    :param camera_names: the cameras of the image observations.
    :param camera_heights: image height in pixels.
    :param camera_widths: image width in pixels.
    :param camera_depths: add ``<camera>_depth`` images (float32, in [0, 1]).
    :param render_mode: None or ``"rgb_array"`` (offscreen, headless: ``MUJOCO_GL=egl`` or ``osmesa``).
    :param render_camera: the camera of :meth:`render`.
    :param render_width: width of :meth:`render`'s image.
    :param render_height: height of :meth:`render`'s image.
    :param hard_reset: rebuild the MuJoCo model on every reset (robosuite's default; 100x slower resets).
    :param seed: seeds the episodes of ``reset`` calls without a seed (None: fresh entropy).
    :param model_seed: seeds what robosuite draws when it builds the MuJoCo model (Lift's cube size): with
        ``hard_reset=False`` the model is built once, so every env of a config is the same robot scene and
        ``reset(seed=s)`` the same initial state in any copy. (The object of the ``*Single`` tasks is drawn per
        episode, from the reset seed.)
    :param suite_kwargs: further ``robosuite.make`` arguments (``reward_scale``, ``initialization_noise``,
        ``table_full_size``, a task's own options...).
    :raises ValueError: for an unknown task or robot, a multi-robot request, a robosuite argument the task does
        not take, a bad horizon, frequency, image size, key or render mode.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        robots: str = "Panda",
        controller: str | dict[str, Any] | None = None,
        horizon: int = 500,
        control_freq: float = 20,
        reward_shaping: bool = True,
        obs_keys: Sequence[str] | None = None,
        use_camera_obs: bool = False,
        camera_names: str | Sequence[str] = "agentview",
        camera_heights: int = 84,
        camera_widths: int = 84,
        camera_depths: bool = False,
        render_mode: str | None = None,
        render_camera: str = "frontview",
        render_width: int = 256,
        render_height: int = 256,
        hard_reset: bool = False,
        seed: int | None = None,
        model_seed: int = 0,
        **suite_kwargs: Any,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode {render_mode!r} is not supported: use 'rgb_array' (offscreen, headless; "
                "record_video and the docs' pictures use it) or None"
            )
        if not isinstance(robots, str):
            raise ValueError(f"these envs take one single-arm robot by name, got robots={robots!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        if (
            isinstance(control_freq, bool)
            or not isinstance(control_freq, (int, float, np.integer, np.floating))
            or not np.isfinite(control_freq)
            or control_freq <= 0
        ):
            raise ValueError(f"control_freq must be a positive number of steps per second, got {control_freq!r}")
        for name, size in (
            ("camera_heights", camera_heights),
            ("camera_widths", camera_widths),
            ("render_width", render_width),
            ("render_height", render_height),
        ):
            if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
                raise ValueError(f"{name} must be an int >= 1 (pixels), got {size!r}")
        if isinstance(obs_keys, str):
            obs_keys = [obs_keys]
        for managed in ("ignore_done", "has_renderer", "has_offscreen_renderer", "robots"):
            if managed in suite_kwargs:
                raise ValueError(
                    f"{managed} is set by RobosuiteEnv (the horizon is its truncation, renderers follow "
                    "render_mode and use_camera_obs): leave it out"
                )
        suite = _import_robosuite()
        single_arm = [name for name in suite.ALL_ENVIRONMENTS if not name.startswith("TwoArm")]
        if task not in single_arm:
            raise ValueError(
                f"unknown or unsupported robosuite task {task!r}: these envs wrap the single-arm tasks "
                f"{', '.join(single_arm)}"
            )
        if robots not in suite.ALL_ROBOTS:
            raise ValueError(f"unknown robosuite robot {robots!r}: robosuite has {', '.join(suite.ALL_ROBOTS)}")
        accepted = inspect.signature(suite.environments.base.REGISTERED_ENVS[task].__init__).parameters
        unknown = sorted(set(suite_kwargs) - set(accepted))
        if unknown and not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in accepted.values()):
            raise ValueError(
                f"robosuite's {task} takes no argument {', '.join(unknown)}; it takes "
                f"{', '.join(name for name in accepted if name != 'self')}"
            )
        cameras = [camera_names] if isinstance(camera_names, str) else list(camera_names)
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"camera_names has repeated cameras: {cameras}")
        self.task = task
        self.robots = robots
        self.horizon = int(horizon)
        self.render_mode = render_mode
        self.render_camera = render_camera
        self.render_width = int(render_width)
        self.render_height = int(render_height)
        self.metadata = {**type(self).metadata, "render_fps": control_freq}
        controller_configs = _controller_config(suite, controller, robots)
        try:
            with _quiet_robosuite(logging.WARNING):
                #: the robosuite env itself
                self.robosuite_env = suite.make(
                    task,
                    robots=robots,
                    controller_configs=controller_configs,
                    horizon=self.horizon,
                    ignore_done=True,  # the horizon is this wrapper's truncation: robosuite's done is a task end
                    control_freq=control_freq,
                    reward_shaping=reward_shaping,
                    has_renderer=False,
                    has_offscreen_renderer=use_camera_obs or render_mode is not None,
                    use_camera_obs=use_camera_obs,
                    camera_names=cameras,
                    camera_heights=camera_heights,
                    camera_widths=camera_widths,
                    camera_depths=camera_depths,
                    hard_reset=hard_reset,
                    seed=model_seed,
                    **suite_kwargs,
                )
        except AttributeError as exc:
            if controller is None:
                raise
            # e.g. robosuite 1.5.2's own JOINT_VELOCITY controller (a property without a setter)
            raise ValueError(
                f"robosuite could not build {robots} with controller {controller!r} ({type(exc).__name__}: {exc}); "
                "OSC_POSE, OSC_POSITION, JOINT_POSITION, JOINT_TORQUE and IK_POSE build with robosuite 1.5.2"
            ) from exc
        self._reseed(seed)
        self._flip_images = suite.macros.IMAGE_CONVENTION == "opengl"  # robosuite's images are upside down
        if obs_keys is None:
            obs_keys = ["robot0_proprio-state", "object-state"]
            if use_camera_obs:
                obs_keys += [f"{camera}_image" for camera in cameras]
                if camera_depths:
                    obs_keys += [f"{camera}_depth" for camera in cameras]
        self._build_spaces(list(obs_keys))
        self._disable_unused_cameras()
        self._episode_over = True
        self._closed = False

    def _build_spaces(self, obs_keys: list[str]) -> None:
        """The observation and action spaces from robosuite's observation and action specs.

        :param obs_keys: the robosuite entries of the observation.
        :raises ValueError: for an entry robosuite does not produce.
        """
        spec = self.robosuite_env.observation_spec()
        if not obs_keys:
            raise ValueError("obs_keys is empty: name at least one observation entry (or leave it None)")
        unknown = [key for key in obs_keys if key not in spec]
        if unknown:
            hint = (
                " (camera images need use_camera_obs=True)"
                if any(key.endswith(("_image", "_depth")) for key in unknown)
                else ""
            )
            raise ValueError(f"obs_keys {unknown} are not among this task's observations{hint}: {sorted(spec)}")
        if len(set(obs_keys)) != len(obs_keys):
            raise ValueError(f"obs_keys has repeated entries: {obs_keys}")
        segmentations = [key for key in obs_keys if "_segmentation_" in key]
        if segmentations:
            raise ValueError(f"segmentation observations are not supported: {segmentations}")
        self._image_keys = [key for key in obs_keys if key.endswith(("_image", "_depth"))]
        self._state_keys = [key for key in obs_keys if key not in self._image_keys]
        image_spaces: dict[str, spaces.Space] = {}
        for key in self._image_keys:
            shape = np.shape(spec[key])
            if key.endswith("_image"):
                image_spaces[key] = spaces.Box(0, 255, shape, np.uint8)
            else:
                image_spaces[key] = spaces.Box(0.0, 1.0, shape, np.float32)
        state_dim = sum(int(np.size(spec[key])) for key in self._state_keys)
        state_space = spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        self.observation_space: spaces.Space
        if not self._image_keys:
            self.observation_space = state_space
        elif not self._state_keys and len(self._image_keys) == 1:
            self.observation_space = image_spaces[self._image_keys[0]]
        else:
            self.observation_space = spaces.Dict(
                {**image_spaces, **({"state": state_space} if self._state_keys else {})}
            )
        low, high = self.robosuite_env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    def _disable_unused_cameras(self) -> None:
        """Stop robosuite from rendering camera observations that ``obs_keys`` leaves out (~60 ms each)."""
        env = self.robosuite_env
        for name in list(getattr(env, "_observables", {})):
            if name.endswith(("_image", "_depth")) and name not in self._image_keys:
                env.modify_observable(observable_name=name, attribute="enabled", modifier=False)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this env is closed: make a new one")

    def _reseed(self, seed: int | None) -> None:
        """Reseed robosuite's generator in place: its placement samplers and robots hold this very object.

        :param seed: the seed (None: fresh entropy).
        """
        self.robosuite_env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def _image(self, image: np.ndarray, depth: bool) -> np.ndarray:
        image = image[::-1] if self._flip_images else image
        return np.ascontiguousarray(image, dtype=np.float32 if depth else np.uint8)

    def _observation(self, raw: dict[str, np.ndarray]) -> Any:
        """The observation of the declared space from robosuite's observation dict.

        :param raw: robosuite's observations.
        :return: a float32 vector, an image, or a Dict of both.
        """
        state = (
            np.concatenate([np.ravel(raw[key]) for key in self._state_keys], dtype=np.float32)
            if self._state_keys
            else None
        )
        if not self._image_keys:
            return state
        images = {key: self._image(raw[key], key.endswith("_depth")) for key in self._image_keys}
        if isinstance(self.observation_space, spaces.Box):
            return images[self._image_keys[0]]
        return {**images, "state": state} if self._state_keys else images

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Start an episode.

        :param seed: reseeds robosuite's generator (object placement, initial joint noise): the same seed
            gives the same initial state.
        :param options: unused.
        :return: the first observation and ``{"is_success": False...}`` (the task's check on the initial state).
        """
        self._check_open()
        super().reset(seed=seed)
        if seed is not None:
            self._reseed(seed)
        raw = self.robosuite_env.reset()
        self._episode_over = False
        return self._observation(raw), {"is_success": bool(self.robosuite_env._check_success())}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One control step.

        :param action: the controller input (robosuite clips it to the controller's input range).
        :return: observation, reward, terminated (a task end such as Wipe's early terminations), truncated
            (the horizon), info with ``is_success``.
        :raises ValueError: for an action of the wrong shape or with NaN/inf.
        :raises RuntimeError: for a step after the episode ended without ``reset``.
        """
        self._check_open()
        if self._episode_over:
            raise RuntimeError("the episode has ended (or never started): call reset() before step()")
        try:
            raw_action = np.asarray(action)
        except ValueError as exc:  # ragged nested lists
            raise ValueError(f"the action must be an array of shape {self.action_space.shape}: {exc}") from exc
        if raw_action.dtype.kind not in "fiu":
            raise ValueError(
                f"the action must be real numbers of shape {self.action_space.shape}, got dtype {raw_action.dtype}"
            )
        action = raw_action.astype(np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action of shape {action.shape}, expected {self.action_space.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action has NaN or inf entries: {action}")
        raw, reward, done, info = self.robosuite_env.step(action)
        truncated = self.robosuite_env.timestep >= self.horizon
        terminated = bool(done)
        self._episode_over = terminated or truncated
        info = dict(info)
        info["is_success"] = bool(self.robosuite_env._check_success())
        return self._observation(raw), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The ``render_camera`` image (``render_mode="rgb_array"``), height x width x 3 uint8, right side up.

        :return: the image, or None without a render mode.
        """
        self._check_open()
        if self.render_mode is None:
            return None
        image = self.robosuite_env.sim.render(
            camera_name=self.render_camera, width=self.render_width, height=self.render_height
        )
        return np.ascontiguousarray(image[::-1])  # MuJoCo's rows start at the bottom, whatever robosuite's macros

    @property
    def time_limit(self) -> int:
        """The steps after which the env truncates its episodes (its ``horizon``; read by the episodic engine,
        as the ids have no ``TimeLimit``)."""
        return self.horizon

    def close(self) -> None:
        """Free robosuite's simulation and renderer."""
        env = getattr(self, "robosuite_env", None)
        if env is not None and not getattr(self, "_closed", False):
            env.close()
        self._closed = True
