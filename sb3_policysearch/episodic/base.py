"""``EpisodicAlgorithm``: parameter-space policy search around any SB3 policy.

The lecture's trajectory-based loop, as an SB3 algorithm:

1. *explore*: draw a population of actor parameter vectors ``theta_i ~ pi(theta; omega)`` from a search
   optimizer (:mod:`sb3_policysearch.search`);
2. *evaluate*: play episodes with each candidate on the VecEnv, one candidate per env slot, all slots' actions
   from one batched forward pass; the return of a candidate is its mean episode return;
3. *update*: ``tell`` the returns to the optimizer, and write its mean into the policy (``predict`` acts with
   the mean).

What reaches the env is checked on the way: candidates (finite and representable in the actor's float32) and
actions (no NaN) with an error that names the optimizer and its state; what comes back (observations, rewards,
episode lengths) with an error that names the slot and the fix. A generation that fails commits nothing: the
policy, the search distribution and the observation statistics stay as they were. After each update the
optimizer's ``stop()`` criteria are logged and acted on (``on_stop``).
"""

from __future__ import annotations

import inspect
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import (
    ActorCriticCnnPolicy,
    ActorCriticPolicy,
    BasePolicy,
    MultiInputActorCriticPolicy,
)
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import is_vectorized_observation, safe_mean
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.vec_check_nan import VecCheckNan

from sb3_policysearch import search
from sb3_policysearch.common.checkpoint import save_with_state
from sb3_policysearch.common.episode_buffer import env_time_limit
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.common.vec_env import OBSERVATION_TRANSFORMS
from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.episodic.actor import ActorParameters, BatchedActor
from sb3_policysearch.episodic.contexts import (
    CONTEXT_FEATURES,
    Context,
    ContextSpec,
    batch_of_one,
    check_context,
    predict_contextual,
)
from sb3_policysearch.episodic.evaluation import (
    ContextDraw,
    EngineHooks,
    EvaluatorSetup,
    Generation,
    LocalPopulationEvaluator,
    PopulationEvaluation,
    SearchDivergedError,
    job_seeds,
)
from sb3_policysearch.episodic.hyperparameters import (
    apply_schedules,
    check_schedules,
    merge_search_kwargs,
    optimizer_kwargs,
)
from sb3_policysearch.multiagent import ParameterSharingVecEnv
from sb3_policysearch.policies.dmp import DMPPolicy
from sb3_policysearch.policies.goal import GoalErrorPolicy
from sb3_policysearch.policies.linear import LinearPolicy
from sb3_policysearch.policies.promp import ProMPPolicy
from sb3_policysearch.policies.time_indexed import TimeIndexedPolicy, with_horizon

__all__ = ["EpisodicAlgorithm", "SearchDivergedError"]

SelfEpisodic = TypeVar("SelfEpisodic", bound="EpisodicAlgorithm")

_PASSIVE_WRAPPERS = (VecMonitor, VecCheckNan)
_ON_STOP = ("warn", "restart", "stop")
#: the largest magnitude a candidate entry may have: the batched actor holds candidates as float32
_FLOAT32_MAX = float(np.finfo(np.float32).max)
#: the numerical failures of an update that mean the search distribution diverged
_DIVERGENCE_ERRORS = (OverflowError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError)


def describe_search(optimizer: Any) -> str:
    """One line on the state of a search optimizer, for error messages: its class, generation, step size, the
    range of its per-coordinate standard deviations and whether its mean is finite.

    :param optimizer: a ``SearchOptimizer`` or ``ContextualSearchOptimizer``.
    :return: e.g. ``"CMAESOptimizer at generation 12, sigma 3.1e+154, std in [1e+150, 4e+154], finite mean"``.
    """
    parts = [f"{type(optimizer).__name__} at generation {getattr(optimizer, 'generation', '?')}"]
    sigma = getattr(optimizer, "sigma", None)
    if isinstance(sigma, (int, float, np.floating)):
        parts.append(f"sigma {float(sigma):.3g}")
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            std = np.asarray(optimizer.dist.std, dtype=np.float64).reshape(-1)
            parts.append(f"std in [{np.min(std):.3g}, {np.max(std):.3g}]")
        except (AttributeError, TypeError, ValueError):
            pass
        mean = getattr(optimizer, "mean", None)
        if mean is None:
            mean = getattr(optimizer, "gain", None)
        if mean is not None:
            finite = bool(np.all(np.isfinite(np.asarray(mean, dtype=np.float64))))
            parts.append("finite mean" if finite else "NON-FINITE mean")
    return ", ".join(parts)


def _checked_initial_mean(value: Any, dim: int) -> np.ndarray:
    """A saved initial search mean (where ``on_stop="restart"`` starts again), refused unless it is a finite real
    vector of the actor's length.

    :param value: what the checkpoint holds.
    :param dim: the actor's number of parameters.
    :return: the vector as float64 ``(dim,)``.
    :raises ValueError: naming what is wrong (the checkpoint is corrupted, or not of this policy).
    """
    if not isinstance(value, np.ndarray):
        found = f"an object of type {type(value).__name__}"
    elif value.dtype.kind not in "iuf":
        found = f"an array of dtype {value.dtype}"
    elif value.shape != (dim,):
        found = f"an array of shape {value.shape}"
    else:
        vector = value.astype(np.float64)  # (compared in float64: a float16 bound would round to inf)
        if bool(np.all(np.abs(vector) <= _FLOAT32_MAX)):
            return vector
        found = "a vector with NaN, inf or entries beyond float32"
    raise ValueError(
        f"the saved initial search mean (_initial_search_mean, where on_stop='restart' starts the search again) "
        f"must be a finite real vector of the actor's {dim} parameters; the checkpoint holds {found}: it is "
        "corrupted or was saved for another policy"
    )


def check_action_space(action_space: spaces.Space) -> None:
    """Reject action spaces that episodic search cannot act in.

    :param action_space: the env's action space.
    :raises ValueError: for non-Box/Discrete spaces and for Box spaces with infinite bounds.
    """
    if isinstance(action_space, spaces.Discrete):
        return
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"unsupported action space {action_space}: episodic search supports Box and Discrete actions")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"the Box action space {action_space} has infinite bounds; the deterministic actor's actions are "
            "clipped to the bounds, so they must be finite: wrap the env with gymnasium.wrappers.ClipAction "
            "or RescaleAction, or declare finite bounds"
        )


def _check_observation_space(policy_class: type[BasePolicy], obs_space: spaces.Space) -> None:
    if not isinstance(obs_space, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict)):
        raise ValueError(
            f"unsupported observation space {obs_space}: use Box, Discrete, MultiDiscrete, MultiBinary or Dict"
        )
    if isinstance(obs_space, spaces.Dict) and issubclass(policy_class, ActorCriticPolicy):
        if not issubclass(policy_class, MultiInputActorCriticPolicy):
            raise ValueError(
                f"{policy_class.__name__} cannot take the Dict observation space {obs_space}: "
                "use 'MultiInputPolicy' or 'LinearPolicy'"
            )
    if not isinstance(obs_space, spaces.Dict) and issubclass(policy_class, MultiInputActorCriticPolicy):
        raise ValueError(
            f"MultiInputPolicy needs a Dict observation space, got {obs_space}: use 'MlpPolicy' or 'LinearPolicy'"
        )


class EpisodicAlgorithm(BaseAlgorithm):
    """Base class of the episodic (parameter-space) algorithms.

    :param policy: ``"LinearPolicy"``, ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"`` or a policy
        class (an SB3 ``ActorCriticPolicy`` subclass, :class:`LinearPolicy`, or a policy with
        ``episodic_actor()``).
    :param env: a VecEnv, a Gymnasium env, or an env id (then ``n_envs`` copies in a DummyVecEnv).
    :param sigma: initial standard deviation of the search distribution.
    :param population_size: candidates per generation (default: the optimizer's, rounded up to a multiple of the
        number of env slots, and even).
    :param n_episodes: episodes per candidate; its return is the mean over them.
    :param common_random_numbers: all candidates of a generation play episodes with the same reset seeds.
    :param normalize_obs: ARS-style running observation normalisation (frozen within a generation); default on,
        except when ``init_policy`` is given (its weights expect raw observations).
    :param init_policy: an SB3 policy or algorithm (e.g. a trained PPO) whose policy class, architecture and
        weights are copied; the search starts at its actor parameters.
    :param search_kwargs: hyperparameters of the search optimizer, beside (or instead of) the subclass's named
        arguments; a value given both ways, differently, is refused, and so is one the optimizer that is built
        does not take (e.g. ``diagonal`` with ``context=...``).
    :param context: makes the search contextual, ``pi(theta | c) = N(M phi(c), Sigma)``: the key of a Dict
        observation (e.g. ``"desired_goal"``), a list of indices into a flat Box observation (e.g. robosuite
        Lift's ``gripper_to_cube_pos``, ``[57, 58, 59]``), or a function from a batch of observations to contexts
        ``(n, k)`` (a key or indices save as plain data; a function must be passed back to ``load_checkpoint`` in
        ``custom_objects``).
        The context is read from each episode's first observation, and the candidate is drawn for it; each
        group of ``candidates_per_context`` candidates gets its own reset seed (common random numbers would give
        every candidate the same context). ``predict`` acts with ``M phi(c)`` for the context of the observation
        it is given.
    :param candidates_per_context: with ``context``, candidates that share a reset seed and so a context: common
        random numbers within the group, whose returns contextual REPS then compares against a value of their
        own context (default: the whole generation with a context-free mean, so that contexts vary across
        generations and the reused samples keep their own context values; else 1, a fresh context per candidate
        as in Kupcsik et al.).
    :param context_features: the search mean's features: ``"linear"`` (``M [1, c]``), ``"quadratic"``
        (``M [1, c, c_i c_j]``, for parameters nonlinear in the context), ``"constant"`` (one mean
        for every context; the context still enters the dual through its value baseline), or ``"auto"``
        (default): constant when the policy takes the context as an input itself (a policy class with
        ``context_inputs`` naming the key, e.g. ``GoalErrorPolicy`` and ``desired_goal``), else linear.
    :param n_envs: number of env copies when ``env`` is an env id.
    :param policy_kwargs: keyword arguments of the policy.
    :param stats_window_size: episodes averaged for ``rollout/ep_rew_mean``.
    :param tensorboard_log: tensorboard log folder.
    :param verbose: 0 none, 1 training info, 2 debug.
    :param seed: seed of the optimizer, the episode seeds and the policy init.
    :param device: torch device of the policy (the CPU is right for small actors).
    :param _init_setup_model: build the model at construction.
    :param max_episode_steps: the most steps an episode may take; an episode that runs longer stops training
        with an :class:`~sb3_policysearch.common.episode_buffer.EndlessEpisodeError` naming the fix (None: the
        env's ``TimeLimit``, ``spec.max_episode_steps``, when every slot has one, else 100_000).
    :param on_stop: what to do when the optimizer's ``stop()`` names a termination criterion after a generation
        (they are logged as ``train/stop`` either way): ``"warn"`` (default) warns once per criterion and goes
        on; ``"restart"`` re-initialises the search distribution (CMA-ES: its IPOP restart, twice the
        population; the others: the initial mean and ``sigma``; counted in ``train/search_restarts``);
        ``"stop"`` ends ``learn`` after that generation.
    :param population_evaluator: what plays each generation's episodes (a
        :class:`~sb3_policysearch.episodic.evaluation.PopulationEvaluation`): None (default) plays them on the
        training env's slots; ``sb3_policysearch.distributed.RayPopulationEvaluator(...)`` on Ray workers, with the
        same results for the same seeds. It is not saved: pass it again to ``load(..., population_evaluator=...)``.
    :param _search_hyperparameters: the subclass's named hyperparameters of its optimizer (merged with
        ``search_kwargs``).
    """

    #: the search optimizer class (a subclass sets it)
    optimizer_class: ClassVar[type[search.SearchOptimizer] | None] = None
    #: the contextual optimizer class used with ``context=...`` (None: the algorithm has no contextual form)
    contextual_optimizer_class: ClassVar[type[search.ContextualSearchOptimizer] | None] = None
    #: the hyperparameters that may be SB3 schedules of the progress remaining (the optimizer's step sizes)
    schedulable: ClassVar[tuple[str, ...]] = ()
    #: the hyperparameters the user set (a named argument off its default, or a ``search_kwargs`` entry)
    _explicit_search_keys: list[str] | tuple[str, ...] = ()
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "LinearPolicy": LinearPolicy,
        "GoalErrorPolicy": GoalErrorPolicy,
        "DMPPolicy": DMPPolicy,
        "ProMPPolicy": ProMPPolicy,
        "MlpPolicy": ActorCriticPolicy,
        "CnnPolicy": ActorCriticCnnPolicy,
        "MultiInputPolicy": MultiInputActorCriticPolicy,
    }
    policy: BasePolicy
    #: keep each episode's reward sequence and hand it to ``tell(..., step_rewards=)`` (PI2's per-step costs)
    record_step_rewards: bool = False

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.1,
        population_size: int | None = None,
        n_episodes: int = 1,
        common_random_numbers: bool = True,
        normalize_obs: bool | None = None,
        init_policy: BasePolicy | BaseAlgorithm | None = None,
        search_kwargs: dict[str, Any] | None = None,
        context: Context | None = None,
        candidates_per_context: int | None = None,
        context_features: str = "auto",
        n_envs: int = 8,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        max_episode_steps: int | None = None,
        on_stop: str = "warn",
        population_evaluator: PopulationEvaluation | None = None,
        _search_hyperparameters: dict[str, Any] | None = None,
    ):
        if isinstance(init_policy, BaseAlgorithm):
            init_policy = init_policy.policy
        self._init_policy_state: dict[str, th.Tensor] | None = None
        if init_policy is not None:
            if "keyframes" in (policy_kwargs or {}):
                raise ValueError(
                    "init_policy gives the primitive's weights, which keyframes would set too: pass one of them "
                    "(keyframes in a fresh policy_kwargs, or an init_policy fitted to them)"
                )
            policy = type(init_policy)
            ctor = init_policy._get_constructor_parameters()
            for key in ("observation_space", "action_space", "lr_schedule"):
                ctor.pop(key, None)
            policy_kwargs = {**ctor, **(policy_kwargs or {})}
            self._init_policy_state = {k: v.detach().clone() for k, v in init_policy.state_dict().items()}
        #: the registered env id the model was built from (None: a VecEnv was passed); remote evaluators build
        #: their env copies from it
        self._env_id: str | None = env if isinstance(env, str) else None
        if isinstance(env, str):
            ensure_registered(env)
            env = make_vec_env(env, n_envs=n_envs, seed=seed)
        if env is not None:
            check_action_space(env.action_space)
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        if on_stop not in _ON_STOP:
            raise ValueError(f"on_stop must be one of {', '.join(map(repr, _ON_STOP))}, got {on_stop!r}")
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1 (or None for the default), got {max_episode_steps}")
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=0.0,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            monitor_wrapper=True,
            seed=seed,
            supported_action_spaces=(spaces.Box, spaces.Discrete),
        )
        self.sigma = float(sigma)
        self.population_size = population_size
        self.n_episodes = int(n_episodes)
        self.common_random_numbers = bool(common_random_numbers)
        extractor = (policy_kwargs or {}).get("features_extractor_class")
        if getattr(self.policy_class, "needs_raw_observations", False):
            if normalize_obs:
                raise ValueError(
                    f"{self.policy_class.__name__} reads positions from the observations in the env's units: it "
                    "cannot take normalized observations (leave normalize_obs unset or False)"
                )
            normalize_obs = False
        elif getattr(extractor, "needs_raw_observations", False):
            if normalize_obs:
                raise ValueError(
                    f"the features extractor {getattr(extractor, '__name__', extractor)} reads a 0/1 mask from the "
                    "observations: it cannot take normalized observations, which would shift and scale the mask "
                    "(leave normalize_obs unset or False)"
                )
            normalize_obs = False
        self.normalize_obs = (init_policy is None) if normalize_obs is None else bool(normalize_obs)
        self.search_kwargs, self._explicit_search_keys = merge_search_kwargs(
            type(self), _search_hyperparameters or {}, search_kwargs
        )
        check_schedules(type(self).__name__, self.schedulable, self.search_kwargs)
        self.context = None if context is None else check_context(context)
        if context_features not in CONTEXT_FEATURES:
            raise ValueError(
                f"context_features must be one of {', '.join(map(repr, CONTEXT_FEATURES))}, got {context_features!r}"
            )
        self.context_features = context_features
        if candidates_per_context is not None and candidates_per_context < 1:
            raise ValueError(f"candidates_per_context must be >= 1, got {candidates_per_context}")
        self.candidates_per_context = candidates_per_context
        if context is not None and self.contextual_optimizer_class is None:
            raise ValueError(f"{type(self).__name__} has no contextual form: use REPS or MORE for context=...")
        # refuse hyperparameters the optimizer to be built does not take before anything is built
        optimizer_kwargs(type(self).__name__, self._optimizer_class(), self.search_kwargs, self._explicit_search_keys)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.on_stop = on_stop
        self.population_evaluator = population_evaluator
        self._local_evaluator: LocalPopulationEvaluator | None = None
        self.n_search_restarts = 0
        self._stop_warned: set[str] = set()
        self._stop_requested = False
        #: the search's initial mean, where ``on_stop="restart"`` starts again (set by ``_setup_model``)
        self._initial_search_mean: np.ndarray | None = None
        self.n_generations = 0
        self.obs_normalizer: ObsNormalizer | None = None
        self._episode_rng: np.random.Generator | None = None
        self._search_state: dict[str, Any] | None = None
        #: the search optimizer (a ContextualSearchOptimizer with context=...)
        self.search: search.AskTellOptimizer[Any]
        self._predict_actors: dict[int, BatchedActor] = {}
        self._written_actor: np.ndarray | None = None
        self.actor: ActorParameters
        self.batched: BatchedActor | None = None
        if self.env is not None:
            self._check_vec_env(self.env)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_vec_env(env: VecEnv) -> None:
        wrapped: Any = env
        swarm = isinstance(env.unwrapped, ParameterSharingVecEnv)
        while isinstance(wrapped, VecEnvWrapper):
            # passive wrappers, and those that transform each slot's observation without state (the slot resets
            # pass through them: SB3's VecTransposeImage, which SB3 adds itself for CnnPolicy on images)
            if swarm and not isinstance(wrapped, _PASSIVE_WRAPPERS):
                raise ValueError(
                    f"{type(wrapped).__name__} is not supported around a ParameterSharingVecEnv: episodic search "
                    "resets and steps its copies directly, past the wrappers; use VecMonitor (or ActiveVecMonitor) "
                    "only (and normalize_obs=True instead of VecNormalize, except with a mean-embedding extractor)"
                )
            if not isinstance(wrapped, _PASSIVE_WRAPPERS + OBSERVATION_TRANSFORMS):
                raise ValueError(
                    f"{type(wrapped).__name__} is not supported: episodic search resets env slots one by one "
                    "(for common random numbers), which bypasses VecEnv wrappers that transform observations "
                    "with state. Use normalize_obs=True instead of VecNormalize, and gymnasium wrappers inside "
                    "the VecEnv."
                )
            wrapped = wrapped.venv

    def _check_swarm_context(self) -> None:
        """Contextual search plays single-agent slots: refuse it on a ParameterSharingVecEnv."""
        if self.context is not None and self._swarm() is not None:
            raise ValueError(
                "contextual search is not supported on a ParameterSharingVecEnv: a candidate is a whole swarm copy, "
                "which has no single context; drop context=..."
            )

    def _setup_model(self) -> None:
        self._check_swarm_context()
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        _check_observation_space(self.policy_class, self.observation_space)
        if issubclass(self.policy_class, TimeIndexedPolicy):  # built for the episode length: the env's time limit
            horizon = self.max_episode_steps or env_time_limit(self.env)
            self.policy_kwargs = with_horizon(self.policy_kwargs, horizon, self.policy_class.__name__)
        try:
            self.policy = self.policy_class(
                self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
            ).to(self.device)
        except (TypeError, AssertionError, KeyError) as exc:
            raise ValueError(
                f"{self.policy_class.__name__} cannot be built for observation space {self.observation_space} "
                f"and action space {self.action_space}: {exc}"
            ) from exc
        self.policy.set_training_mode(False)
        if self._init_policy_state is not None:
            self.policy.load_state_dict(self._init_policy_state)
            self._init_policy_state = None
        self.actor = ActorParameters(self.policy)
        #: the actor vector the engine last wrote into the policy (a different one at learn(): the user changed it)
        self._written_actor = self.actor.get_vector()
        seeds = np.random.SeedSequence(self.seed).spawn(2)
        if self._initial_search_mean is None:
            self._initial_search_mean = self.actor.get_vector()
        else:  # a loaded model keeps the one it was trained from (read from a file: checked before it is used)
            self._initial_search_mean = _checked_initial_mean(self._initial_search_mean, self.actor.dim)
        self.search = self._make_search(self.actor.get_vector(), int(seeds[0].generate_state(1)[0]), None)
        if self._search_state is not None:  # restored by load()
            self.search.load_state_dict(self._search_state)
            self._search_state = None
        self.population_size = self.search.population_size
        if self._episode_rng is None:
            self._episode_rng = np.random.default_rng(seeds[1])
        if self.normalize_obs and self.obs_normalizer is None:
            shared = getattr(self.policy, "shared_normalization", ())
            self.obs_normalizer = ObsNormalizer(self.observation_space, shared=shared)
        self.batched = None
        self._predict_actors = {}
        if self.env is not None:
            self._make_batched()

    def _make_search(self, mean: np.ndarray, seed: int, population_size: int | None) -> search.AskTellOptimizer[Any]:
        """A fresh search optimizer of this algorithm (its contextual form with ``context``).

        :param mean: its initial mean.
        :param seed: its seed.
        :param population_size: its population (None: ``self.population_size``, else the default).
        :return: the optimizer.
        """
        optimizer_class = self._optimizer_class()
        # (the optimizers' constructors differ beyond these arguments)
        factory: Callable[..., search.AskTellOptimizer[Any]] = optimizer_class
        kwargs = optimizer_kwargs(type(self).__name__, optimizer_class, self.search_kwargs, self._explicit_search_keys)
        spec = self._context_spec()
        if spec is not None:
            kwargs.update(spec.optimizer_kwargs())
        elif "generation_offsets" in inspect.signature(optimizer_class).parameters:
            # under common random numbers returns compare within a generation only
            kwargs["generation_offsets"] = self.common_random_numbers
        return factory(
            self.actor.dim,
            mean=mean,
            sigma=self.sigma,
            seed=seed,
            population_size=population_size or self.population_size or self._default_population(optimizer_class),
            **kwargs,
        )

    def _optimizer_class(self) -> type[search.AskTellOptimizer[Any]]:
        """The optimizer class this model builds: the contextual form with ``context=...``."""
        optimizer_class = self.optimizer_class if self.context is None else self.contextual_optimizer_class
        if optimizer_class is None:
            raise TypeError(f"{type(self).__name__} names no optimizer_class (a subclass of EpisodicAlgorithm sets it)")
        return optimizer_class

    # ------------------------------------------------------------------ contexts
    def _context_spec(self) -> ContextSpec | None:
        """The context choices (:mod:`sb3_policysearch.episodic.contexts`), or None without ``context``."""
        if self.context is None:
            return None
        return ContextSpec(
            self.context,
            self.context_features,
            self.candidates_per_context,
            self.policy_class,
            self.observation_space,
        )

    def contexts_of(self, observation: Any) -> np.ndarray:
        """The contexts of a batch of (raw) observations.

        :param observation: a batch of observations (array or dict of arrays).
        :return: contexts ``(n, k)`` (``(1, k)`` for a single observation).
        """
        spec = self._context_spec()
        assert spec is not None, "contexts_of needs context=..."
        if not is_vectorized_observation(observation, self.observation_space):
            observation = batch_of_one(observation)
        return spec.contexts_of(observation)

    def _context_free_mean(self) -> bool:
        """Whether the contextual search mean ignores the context (see :meth:`ContextSpec.context_free_mean`)."""
        spec = self._context_spec()
        return spec is not None and spec.context_free_mean()

    def _group_size(self) -> int:
        """Candidates per context (see :meth:`ContextSpec.group_size`)."""
        spec = self._context_spec()
        assert spec is not None, "candidates per context need context=..."
        return spec.group_size(int(self.search.population_size))

    def _context_dim(self) -> int:
        spec = self._context_spec()
        assert spec is not None, "a context dimension needs context=..."
        return spec.context_dim()

    def _default_population(self, optimizer_class: type[search.AskTellOptimizer[Any]]) -> int | None:
        """The optimizer's default population, rounded up to a multiple of the env slots (and of the candidates
        per context when contextual; even), so that the last round of a generation does not leave slots idle."""
        default = getattr(optimizer_class, "default_population_size", None)
        if default is None or self.env is None:
            return None
        spec = self._context_spec()
        if spec is not None:
            n, step = spec.default_population(default, self.actor.dim, self.env.num_envs)
        else:
            n, step = default(self.actor.dim), self._parallel_candidates()
        n = int(np.ceil(n / step)) * step
        return n if n % 2 == 0 else n + step

    def _swarm(self) -> ParameterSharingVecEnv | None:
        """The ParameterSharingVecEnv under the training env (one candidate per copy), or None."""
        unwrapped = None if self.env is None else self.env.unwrapped
        return unwrapped if isinstance(unwrapped, ParameterSharingVecEnv) else None

    def _parallel_candidates(self) -> int:
        """How many candidates play at once: one per env slot, or one per copy of a ParameterSharingVecEnv."""
        assert self.env is not None
        swarm = self._swarm()
        return self.env.num_envs if swarm is None else len(swarm.envs)

    def _make_batched(self) -> None:
        assert self.env is not None
        self.batched = BatchedActor(self.actor, self.env.num_envs)
        n_jobs = self.search.population_size * self.n_episodes
        parallel = self._parallel_candidates()
        if n_jobs < parallel:
            what = "env slots" if self._swarm() is None else "copies of the ParameterSharingVecEnv"
            warnings.warn(
                f"population_size * n_episodes = {n_jobs} is smaller than the {parallel} {what}: some stay idle",
                stacklevel=3,
            )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Replace the training env (same spaces).

        :param env: the new env.
        :param force_reset: reset it at the next ``learn``.
        """
        super().set_env(env, force_reset=force_reset)
        self._env_id = None
        assert self.env is not None
        self._check_vec_env(self.env)
        self._check_swarm_context()
        self._make_batched()

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "search",
            "actor",
            "batched",
            "_init_policy_state",
            "_predict_actors",
            "_stop_warned",
            "_stop_requested",
            "_written_actor",
            "population_evaluator",
            "_local_evaluator",
            "_env_id",  # (a loaded model plays on the env it is given)
        ]

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """Save as an SB3 zip, with the complete search state (distribution, step statistics, RNGs), and the
        same state pickle-free (:func:`sb3_policysearch.hub.load_checkpoint` reads it).

        :param path: file path or buffer.
        :param exclude: attribute names not to save.
        :param include: attribute names to save in addition.
        """
        self._search_state = self.search.state_dict()
        try:
            save_with_state(self, path, exclude=exclude, include=include)
        finally:
            self._search_state = None

    # ------------------------------------------------------------------ parameters
    def get_actor_vector(self) -> np.ndarray:
        """The policy's actor parameters (the search mean after training) as one vector.

        :return: vector ``(dim,)``.
        """
        return self.actor.get_vector()

    def set_actor_vector(self, vector: np.ndarray) -> None:
        """Write an actor vector into the policy (``predict`` then acts with it) and centre the search there
        (when contextual: for every context).

        :param vector: vector of length ``self.actor.dim``.
        """
        self.actor.set_vector(vector)
        self.search.set_mean(vector)
        self._written_actor = self.actor.get_vector()

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Act with the mean of the search distribution (the actor is deterministic).

        :param observation: observation(s).
        :param state: what the last call returned, or None to start every episode (SB3's recurrent contract): a
            time-indexed policy's state (``DMPPolicy``, ``ProMPPolicy``) and, with ``context=...``, the context
            each episode started with (held, as in training); unused otherwise.
        :param episode_start: per env, whether its episode starts with this observation.
        :param deterministic: ignored: episodic policies act deterministically.
        :return: the action(s) and the state (``None`` for a policy without one and no context).
        """
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "predict() got a tuple (obs, info) instead of an observation: you are probably mixing Gym API with "
                "SB3 VecEnv API: `obs, info = env.reset()` (Gymnasium) vs `obs = vec_env.reset()` (SB3 VecEnv); "
                "pass the observation alone"
            )
        if self.context is not None:
            return self._predict_contextual(observation, state, episode_start)
        if self.obs_normalizer is not None:
            observation = self.obs_normalizer.normalize(observation)
        return self.policy.predict(observation, state, episode_start, deterministic=True)

    def _predict_contextual(
        self, observation: Any, state: tuple[np.ndarray, ...] | None, episode_start: np.ndarray | None
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        spec = self._context_spec()
        assert spec is not None
        return predict_contextual(
            spec,
            observation,
            self.observation_space,
            self.actor,
            self._predict_actors,
            self.search,
            self.obs_normalizer,
            state,
            episode_start,
        )

    # ------------------------------------------------------------------ training
    def learn(
        self: SelfEpisodic,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfEpisodic:
        """Run generations (explore, evaluate, update) until ``total_timesteps`` transitions were played.

        A generation in progress is always completed, so ``learn(n)`` may play more than ``n`` transitions (up to
        one generation: ``population_size * n_episodes`` episodes). ``callback.on_step()`` is called once per
        VecEnv step; returning ``False`` stops training at once (the unfinished generation is dropped, nothing of
        it is committed). With ``on_stop="stop"``, training ends after the generation at which the optimizer's
        ``stop()`` fired. Scheduled hyperparameters (:attr:`schedulable`) take their value at SB3's progress
        remaining before each generation, and are logged as ``train/<name>``.

        :param total_timesteps: environment transitions to train for.
        :param callback: SB3 callback(s).
        :param log_interval: dump the logs every this many generations.
        :param tb_log_name: tensorboard run name (default: the class name).
        :param reset_num_timesteps: start counting from zero.
        :param progress_bar: show a progress bar (needs tqdm and rich).
        :return: the trained model.
        """
        if self.env is None:
            raise ValueError(
                f"this {type(self).__name__} has no env (a model loaded without one): call model.set_env(env) "
                f"before learn(), or load it with {type(self).__name__}.load(path, env=env)"
            )
        total_timesteps, cb = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        cb.on_training_start(locals(), globals())
        assert self.env is not None
        if self.batched is None or self.batched.n_slots != self.env.num_envs:
            self._make_batched()
        self._stop_requested = False
        self._adopt_changed_policy()
        while self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            for key, value in apply_schedules(
                self.search, self.search_kwargs, self._current_progress_remaining
            ).items():
                self.logger.record(f"train/{key}", value)
            if not self._train_generation(cb):
                break
            if self._stop_requested or (log_interval is not None and self.n_generations % log_interval == 0):
                self.dump_logs()
            if self._stop_requested:
                break
        cb.on_training_end()
        return self

    def _step_reward_extras(self, step_rewards: np.ndarray) -> dict[str, Any]:
        """Further arguments of ``tell`` with per-step rewards (PI2-CMA's parameter activations).

        :param step_rewards: the generation's per-step rewards ``(n, T)``.
        :return: keyword arguments (none here).
        """
        return {}

    def _adopt_changed_policy(self) -> None:
        """Centre the search on the policy's parameters when they were changed since the engine last wrote them
        (``model.policy.fit(demo)``, ``load_state_dict``), with a warning: training goes on from what the policy
        holds rather than overwriting it. A change of the search's own mean stands. (Contextual searches keep their
        mean ``M``.)"""
        if self.context is not None or not isinstance(self.search, search.SearchOptimizer):
            return
        current = self.actor.get_vector()
        with np.errstate(over="ignore", invalid="ignore"):
            mean = self.search.mean.astype(np.float32).astype(np.float64)
        written = self._written_actor
        if np.array_equal(current, mean) or (written is not None and np.array_equal(current, written)):
            return  # the policy holds the mean, or what the engine wrote (a change of the search itself stands)
        warnings.warn(
            f"the policy's parameters differ from the search mean (changed since the last generation, e.g. by "
            f"{type(self.policy).__name__}.fit or load_state_dict): the search continues from the policy's parameters "
            "(model.set_actor_vector does this explicitly)",
            stacklevel=3,
        )
        self.search.set_mean(current)

    def _train_generation(self, callback: BaseCallback) -> bool:
        """One explore -> evaluate -> update step. Returns False when a callback stopped training.

        A generation that raises commits nothing: the observations it visited are dropped from the normaliser's
        pending statistics, and the policy keeps its parameters (the search distribution is only changed by a
        ``tell`` that returned).
        """
        contextual = self.context is not None
        n = self.search.population_size
        thetas = np.zeros((n, self.actor.dim)) if contextual else self.search.ask()
        if not contextual:
            self._check_candidates(thetas, np.arange(n))
        contexts: np.ndarray | None = None
        callback.on_rollout_start()
        try:
            result = self._evaluate_population(thetas, callback, draw_for_context=contextual)
            if result is None:  # a callback stopped training mid-generation: its observations are dropped
                if self.obs_normalizer is not None:
                    self.obs_normalizer.discard()
                return False
            returns, contexts, step_rewards = result
            callback.on_rollout_end()
            try:
                if step_rewards is not None:
                    if contexts is not None:
                        raise ValueError(
                            "per-step rewards are for non-contextual optimizers; this search is contextual"
                        )
                    # (an optimizer that takes per-step rewards: PI2-CMA, with record_step_rewards)
                    stats = cast(Any, self.search).tell(
                        thetas, returns, step_rewards=step_rewards, **self._step_reward_extras(step_rewards)
                    )
                else:
                    stats = self.search.tell(thetas, returns, contexts)
            except _DIVERGENCE_ERRORS as exc:
                raise SearchDivergedError(
                    f"the update of {describe_search(self.search)} failed numerically ({type(exc).__name__}: {exc}):"
                    " the search distribution diverged. Pass on_stop='restart' (or 'stop') to act on the "
                    "optimizer's stop() criteria, or a smaller sigma"
                ) from exc
            self._act_on_stop()
            # the policy holds the mean (at the generation's average context, when contextual)
            if isinstance(self.search, search.SearchOptimizer):
                mean = self.search.mean
            else:
                assert contexts is not None
                mean = self.search.mean_for(contexts.mean(axis=0, keepdims=True))[0]
            if not bool(np.all(np.abs(mean) <= _FLOAT32_MAX)):
                raise SearchDivergedError(
                    f"the search mean is not finite after the update: {describe_search(self.search)}. The policy "
                    "keeps its last finite parameters; pass on_stop='restart' to re-initialise the search when its "
                    "stop() criteria fire, or a smaller sigma"
                )
        except Exception:
            if self.obs_normalizer is not None:
                self.obs_normalizer.discard()
            raise
        self.actor.set_vector(mean)
        self._written_actor = self.actor.get_vector()
        if self.obs_normalizer is not None:
            self.obs_normalizer.commit()
        self.n_generations += 1
        for key, value in stats.items():
            self.logger.record(f"train/{key}", value)
        return True

    def _act_on_stop(self) -> None:
        """Log the optimizer's ``stop()`` criteria (``train/stop``, ``train/n_stop``) and act as ``on_stop`` says:
        warn once per criterion, and restart the search or request the end of ``learn``."""
        stop = getattr(self.search, "stop", None)
        reasons = [str(r) for r in stop()] if callable(stop) else []
        self.logger.record("train/stop", ", ".join(reasons) if reasons else "none", exclude="tensorboard")
        self.logger.record("train/n_stop", len(reasons))
        if reasons:
            self._warn_stop(reasons)
            if self.on_stop == "stop":
                self._stop_requested = True
            elif self.on_stop == "restart":
                self._restart_search()
        if self.on_stop == "restart":
            self.logger.record("train/search_restarts", self.n_search_restarts)

    def _warn_stop(self, reasons: list[str]) -> None:
        """Warn once per criterion (over the model's life) that ``stop()`` named it.

        :param reasons: the criteria met.
        """
        new = [r for r in reasons if r not in self._stop_warned]
        if new:
            self._stop_warned.update(new)
            action = {
                "warn": "training goes on (on_stop='warn'; pass on_stop='restart' or 'stop' to act on it)",
                "restart": "the search distribution is re-initialised (on_stop='restart')",
                "stop": "learn() ends after this generation (on_stop='stop')",
            }[self.on_stop]
            warnings.warn(
                f"{type(self).__name__}: the optimizer's termination criteria {new} are met at generation "
                f"{self.n_generations + 1} ({describe_search(self.search)}): {action}",
                stacklevel=5,
            )

    def _restart_search(self) -> None:
        """Re-initialise the search distribution: the optimizer's own ``restart()`` when it has one (CMA-ES's
        IPOP restart: initial mean and step size, twice the population), else a fresh optimizer at the initial
        mean and ``sigma``, seeded from the old one's RNG."""
        own = getattr(self.search, "restart", None)
        if callable(own):
            own()
        else:
            assert self._initial_search_mean is not None
            seed = int(self.search.rng.integers(0, 2**31 - 1))
            self.search = self._make_search(self._initial_search_mean, seed, int(self.search.population_size))
        self.population_size = self.search.population_size
        self.n_search_restarts += 1

    def _check_candidates(self, thetas: np.ndarray, candidates: np.ndarray) -> None:
        """Refuse candidates the actor cannot play: NaN, inf or beyond float32 (what the batched actor holds).

        :param thetas: candidate vectors ``(k, dim)``.
        :param candidates: their indices in the generation ``(k,)``.
        :raises SearchDivergedError: naming the candidates and the optimizer's state.
        """
        ok = np.abs(thetas) <= _FLOAT32_MAX  # False for NaN too
        if bool(ok.all()):
            return
        bad = np.flatnonzero(~ok.all(axis=1))
        n_nan, n_inf = int(np.isnan(thetas).sum()), int(np.isinf(thetas).sum())
        n_big = int((~ok).sum()) - n_nan - n_inf
        raise SearchDivergedError(
            f"the optimizer proposed candidates {candidates[bad][:10].tolist()} that the actor cannot play ({n_nan} "
            f"NaN, {n_inf} inf and {n_big} finite entries beyond float32), before any reached the env: "
            f"{describe_search(self.search)}. Pass on_stop='restart' to re-initialise the search when its stop() "
            "criteria fire, or a smaller sigma"
        )

    def _evaluate_population(
        self, thetas: np.ndarray, callback: BaseCallback, draw_for_context: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None:
        """Play ``n_episodes`` episodes per candidate (with
        :class:`~sb3_policysearch.episodic.evaluation.PopulationEvaluator`); return each candidate's mean episode
        return, its context (when contextual, else None) and, with ``record_step_rewards``, its per-step rewards
        ``(n, T)`` (else None).

        With ``draw_for_context``, each group of ``candidates_per_context`` candidates has its own seed, and
        ``thetas[i]`` is drawn (in place) from the contextual search distribution for the context of its first
        episode. ``num_timesteps`` counts the playing slots' transitions, ``callback.on_step()`` runs once per
        VecEnv step. Returns None when a callback stopped training.
        """
        env, batched, rng = self.env, self.batched, self._episode_rng
        assert env is not None and batched is not None and rng is not None
        assert self.ep_info_buffer is not None

        def count_steps(n: int) -> None:
            self.num_timesteps += n

        def on_step(step_locals: dict[str, Any]) -> bool:
            # what SB3 callbacks read from ``self.locals`` (cheaper than handing over ``locals()`` each step)
            callback.update_locals({"self": self, **step_locals})
            return callback.on_step()

        draw = self._context_draw() if draw_for_context else None
        seeds = job_seeds(
            rng,
            thetas.shape[0],
            self.n_episodes,
            self.common_random_numbers,
            None if draw is None else draw.group_size,
        )
        evaluator = self.population_evaluator
        if evaluator is None:
            if self._local_evaluator is None:
                self._local_evaluator = LocalPopulationEvaluator()
            evaluator = self._local_evaluator
        evaluator.setup(
            EvaluatorSetup(
                env=env,
                batched=batched,
                policy=self.policy,
                actor=self.actor,
                env_id=self._env_id,
                record_step_rewards=self.record_step_rewards,
                max_episode_steps=self.max_episode_steps,
                swarm=self._swarm() is not None,
            )
        )
        hooks = EngineHooks(
            count_steps=count_steps,
            on_step=on_step,
            normalizer=self.obs_normalizer,
            episodes=self.ep_info_buffer,
            successes=self.ep_success_buffer,
            start_time=self.start_time,
            describe_search=lambda: describe_search(self.search),
        )
        result = evaluator.evaluate(Generation(thetas, seeds, self.n_episodes, draw, self._last_obs), hooks)
        if result is None:
            return None
        self._last_obs = result.last_obs
        return result.returns, result.contexts, result.step_rewards

    def _context_draw(self) -> ContextDraw:
        """How the evaluation draws contextual candidates: the context of a candidate's first observation, then
        ``search.ask(contexts=...)`` for it, checked before it reaches the env."""
        spec = self._context_spec()
        assert spec is not None

        def draw(first: Any, cand: int) -> tuple[np.ndarray, np.ndarray]:
            assert spec is not None
            context = spec.contexts_of(first)[0]
            theta = self.search.ask(contexts=context[None])[0]
            self._check_candidates(np.asarray(theta)[None], np.array([cand]))
            return context, theta

        return ContextDraw(
            group_size=spec.group_size(int(self.search.population_size)),
            context_dim=int(self.search.context_dim),
            draw=draw,
        )

    def dump_logs(self) -> None:
        """Write the logs (what SB3's ``LogEveryNTimesteps`` callback calls): generations, episode return, length and
        success rate over the last ``stats_window_size`` episodes, fps, time and timesteps."""
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / elapsed)
        self.logger.record("time/generations", self.n_generations, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        if self.ep_success_buffer:  # filled from info["is_success"] at episode ends, as SB3 does
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)
