"""The action-based algorithms: NAC's direction against the dense F^-1 g, eNAC against the exact natural gradient,
learning (TRPO and NAC solve InvertedPendulum, GPOMDP with a baseline beats REINFORCE without), SB3 behaviour
(tensorboard run names, learn without an env, (2, 2) Box actions, schedules of every step size)."""

import copy
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import EvalCallback, StopTrainingOnRewardThreshold
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule, get_linear_fn, get_schedule_fn
from stable_baselines3.common.vec_env import VecNormalize

import sb3_policysearch.nac.nac as nac_module
import sb3_policysearch.trpo.trpo as trpo_module
from sb3_policysearch import GPOMDP, NAC, REINFORCE, TRPO
from sb3_policysearch.common.policy_gradient import actor_parameters
from tests.envs import Box2x2ActionEnv
from tests.linear_quadratic import GAMMA, HORIZON, MU0, SIGMA0, A, B, LinearQuadratic, Q, R, exact_gradient

ALGOS = [REINFORCE, GPOMDP, NAC, TRPO]


def _small(algo, **extra):
    """Small rollouts and nets: complete episodes for REINFORCE and GPOMDP, n_steps for NAC and TRPO."""
    kwargs = {"n_episodes": 2} if algo in (REINFORCE, GPOMDP) else {"n_steps": 32, "n_critic_updates": 1}
    return {"seed": 0, "policy_kwargs": {"net_arch": [8]}, **kwargs, **extra}


def _set_policy(model, w=(-1.0, -1.0), b=0.5):
    with th.no_grad():
        model.policy.action_net.weight.copy_(th.tensor([list(w)]))
        model.policy.action_net.bias.fill_(b)


def _closed_form_fisher(model, second_moments):
    """blockdiag(2 n for log sigma, E[phi phi'] / sigma^2 for [W b]) in the actor's parameter order, given
    (sum of E[phi phi'], n) over the states averaged."""
    p = model.policy
    sigma2 = float(th.exp(2 * p.log_std.detach())[0])
    starts, pos = {}, 0
    for x in model.actor_params:
        starts[id(x)] = pos
        pos += x.numel()
    f = np.zeros((pos, pos))
    ls, wi, bi = starts[id(p.log_std)], starts[id(p.action_net.weight)], starts[id(p.action_net.bias)]
    f[ls, ls] = 2.0 * second_moments[1]
    f[np.ix_([wi, wi + 1, bi], [wi, wi + 1, bi])] = second_moments[0] / sigma2
    return f


def test_nac_direction_is_the_dense_natural_gradient():
    """On one batch: NAC's conjugate-gradient direction equals (F + damping I)^-1 g with F the closed-form
    Fisher of the linear-Gaussian policy at the batch's states."""
    env = make_vec_env(LinearQuadratic, n_envs=2, seed=0)
    model = NAC("LinearGaussianPolicy", env, n_steps=50, cg_max_steps=50, policy_kwargs={"log_std_init": -1.0})
    _set_policy(model)
    model.train = lambda: None
    model.learn(100)
    samples = model.rollout_buffer.result
    w, g = model.natural_direction(samples)
    phi = th.cat([samples.observations.double(), th.ones(samples.n_samples, 1, dtype=th.float64)], dim=1)
    f = _closed_form_fisher(model, ((phi.T @ phi / samples.n_samples).numpy(), 1.0))
    dense = np.linalg.solve(f + model.cg_damping * np.eye(4), g.double().numpy())
    np.testing.assert_allclose(w.numpy(), dense, rtol=1e-4, atol=1e-6)
    assert np.linalg.norm(dense - g.numpy()) > 0.1 * np.linalg.norm(g.numpy())  # not the vanilla gradient


def test_enac_finds_the_exact_natural_gradient_of_the_episode_distribution():
    """eNAC's compatible weights w = Cov(psi)^-1 Cov(psi, R) estimate F_traj^-1 grad J, with the episode Fisher
    F_traj = sum_t E[F(s_t)] (scores of different steps are uncorrelated), computed here in closed form."""
    env = make_vec_env(LinearQuadratic, n_envs=5, seed=0)
    model = NAC(
        "LinearGaussianPolicy", env, estimator="enac", n_episodes=100, gamma=GAMMA, policy_kwargs={"log_std_init": -1.0}
    )
    _set_policy(model)
    ws = []
    model.train = lambda: ws.append(model.natural_direction(model.rollout_buffer.result)[0].double().numpy())
    model.learn(100 * HORIZON * 60)
    m, s = MU0.copy(), SIGMA0.copy()
    w_pol, b_pol = np.array([[-1.0, -1.0]]), np.array([0.5])
    second = np.zeros((3, 3))
    sigma2 = float(np.exp(-2.0))
    for _ in range(HORIZON):
        phi_mean = np.append(m, 1.0)
        second += np.block([[s, np.zeros((2, 1))], [np.zeros((1, 3))]]) + np.outer(phi_mean, phi_mean)
        closed = A + B @ w_pol
        m = A @ m + B @ (w_pol @ m + b_pol)
        s = closed @ s @ closed.T + sigma2 * B @ B.T
    f_traj = _closed_form_fisher(model, (second, float(HORIZON)))
    w_true = np.linalg.solve(f_traj, exact_gradient(model))
    w_mean = np.mean(ws, axis=0)
    se = np.std(ws, axis=0, ddof=1) / np.sqrt(len(ws))
    assert np.all(np.abs(w_mean - w_true) < 4 * se + 0.05 * np.abs(w_true)), (w_mean, w_true, se)
    assert np.linalg.norm(se) < 0.2 * np.linalg.norm(w_true)


def _solves_inverted_pendulum(model, seed):
    stop = StopTrainingOnRewardThreshold(reward_threshold=999.9, verbose=0)
    eval_cb = EvalCallback(
        make_vec_env("InvertedPendulum-v5", n_envs=1, seed=100 + seed),
        eval_freq=1024,
        n_eval_episodes=3,
        callback_on_new_best=stop,
        verbose=0,
    )
    model.learn(50_000, callback=eval_cb)
    return eval_cb.best_mean_reward, model.num_timesteps


@pytest.mark.parametrize("algo", [TRPO, NAC])
@pytest.mark.parametrize("seed", [1])
def test_trpo_and_nac_solve_inverted_pendulum_within_50k_steps(algo, seed):
    """Measured: both reach 1000 at about 20k steps (n_steps 1024, one env, otherwise defaults); seed 0 too, by
    hand (it takes twice as long, so CI runs seed 1 only)."""
    env = make_vec_env("InvertedPendulum-v5", n_envs=1, seed=seed)
    best, steps = _solves_inverted_pendulum(algo("MlpPolicy", env, n_steps=1024, seed=seed), seed)
    assert best == pytest.approx(1000.0) and steps < 50_000


def _exact_return(model):
    """J = sum_t gamma^t E[r_t] of the current linear-Gaussian policy on the linear-quadratic system."""
    p = model.policy
    w = p.action_net.weight.detach().double().numpy()
    b = p.action_net.bias.detach().double().numpy()
    var = float(np.exp(2 * p.log_std.detach().double().numpy())[0])
    m, s, j = MU0.copy(), SIGMA0.copy(), 0.0
    for t in range(HORIZON):
        mean_a, cov_a = w @ m + b, w @ s @ w.T + var
        j -= GAMMA**t * (np.trace(Q @ s) + m @ Q @ m + np.trace(R @ cov_a) + mean_a @ R @ mean_a)
        closed = A + B @ w
        m = A @ m + B @ mean_a
        s = closed @ s @ closed.T + var * B @ B.T
    return j


def test_gpomdp_with_a_baseline_beats_reinforce_without_one():
    """Same rollouts' budget (300 updates of 10 episodes) and learning rate, 5 seeds, exact final return of the
    mean policy: GPOMDP with the time-dependent optimal baseline ends higher than REINFORCE without a baseline."""
    finals = {"gpomdp": [], "reinforce": []}
    for seed in range(5):
        for name, algo, baseline in (("gpomdp", GPOMDP, "optimal"), ("reinforce", REINFORCE, "none")):
            env = make_vec_env(LinearQuadratic, n_envs=5, seed=seed)
            model = algo(
                "LinearGaussianPolicy",
                env,
                baseline=baseline,
                gamma=GAMMA,
                learning_rate=3e-3,
                seed=seed,
                policy_kwargs={"log_std_init": -1.0},
            )
            _set_policy(model)
            start = _exact_return(model)
            model.learn(10 * HORIZON * 300)
            finals[name].append(_exact_return(model))
    gap = np.array(finals["gpomdp"]) - np.array(finals["reinforce"])
    assert np.median(gap) > 0 and np.sum(gap > 0) >= 4, finals
    assert np.median(finals["gpomdp"]) > start  # it learned


@pytest.mark.parametrize("algo", [REINFORCE, GPOMDP, NAC, TRPO])
def test_save_load_predict_and_vecnormalize(algo, tmp_path):
    """SB3 behaviour: VecNormalize, logger, save/load with identical predictions, continued training."""
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    kwargs = {"n_episodes": 2} if algo in (REINFORCE, GPOMDP) else {"n_steps": 64}
    model = algo("MlpPolicy", env, seed=0, **kwargs)
    model.learn(600)
    obs = env.reset()
    model.save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip", env=env)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    expected = actor_parameters(loaded.policy, exclude_shared=loaded.use_critic)
    assert [id(p) for p in loaded.actor_params] == [id(p) for p in expected]  # recomputed for the loaded policy
    before = copy.deepcopy(loaded.policy.state_dict())
    loaded.learn(400, reset_num_timesteps=False)
    assert loaded.num_timesteps > model.num_timesteps
    changed = any(not th.equal(before[k], v) for k, v in loaded.policy.state_dict().items())
    assert changed


class _ImageDictEnv(gym.Env):
    """A Dict observation with an image and a vector; Discrete actions; reward for matching a bit of the vector."""

    observation_space = spaces.Dict(
        {"image": spaces.Box(0, 255, (36, 36, 3), np.uint8), "vec": spaces.Box(-1, 1, (3,), np.float32)}
    )
    action_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        self.vec = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        return {"image": self.np_random.integers(0, 255, (36, 36, 3), dtype=np.uint8), "vec": self.vec}

    def step(self, action):
        reward = float(int(action) == int(self.vec[0] > 0))
        self.t += 1
        return self._obs(), reward, self.t >= 8, False, {}


@pytest.mark.parametrize("algo", [REINFORCE, GPOMDP, NAC, TRPO])
def test_multi_input_cnn_policy_with_a_shared_extractor(algo):
    """MultiInputPolicy (a CNN for the image) and Discrete actions: the shared features extractor belongs to the
    critic when there is one (TRPO, NAC) and to the actor otherwise (REINFORCE, GPOMDP with the optimal baseline),
    and it trains either way; a progress bar; two runs with one seed are identical."""
    kwargs = {"n_episodes": 4} if algo in (REINFORCE, GPOMDP) else {"n_steps": 16}

    def train(seed):
        model = algo("MultiInputPolicy", make_vec_env(_ImageDictEnv, n_envs=2, seed=seed), seed=seed, **kwargs)
        extractor = {id(p) for p in model.policy.features_extractor.parameters()}
        actor = {id(p) for p in model.actor_params}
        assert extractor and (extractor <= actor if not model.use_critic else not extractor & actor)
        before = [p.detach().clone() for p in model.policy.features_extractor.parameters()]
        model.learn(64, progress_bar=True)
        after = list(model.policy.features_extractor.parameters())
        assert any(not th.equal(b, a) for b, a in zip(before, after, strict=True))
        return th.cat([p.detach().flatten() for p in model.policy.parameters()])

    first, again, other = train(0), train(0), train(1)
    assert th.equal(first, again)
    assert not th.equal(first, other)


@pytest.mark.parametrize("algo", ALGOS)
def test_tensorboard_runs_are_named_after_the_algorithm(algo, tmp_path):
    """SB3's PPO logs to PPO_1, PPO_2, ...; so do these (not to SB3's default OnPolicyAlgorithm_1); an explicit
    tb_log_name wins."""
    model = algo(
        "MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1, seed=0), tensorboard_log=str(tmp_path), **_small(algo)
    )
    model.learn(32)
    model.learn(32, reset_num_timesteps=True)
    model.learn(32, tb_log_name="mine")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"{algo.__name__}_1", f"{algo.__name__}_2", "mine_1"])


@pytest.mark.parametrize("algo", ALGOS)
def test_learn_without_an_env_names_set_env(algo, tmp_path):
    """A model loaded without an env: learn says to call set_env (SB3: a bare AssertionError); after set_env it
    learns."""
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    algo("MlpPolicy", env, **_small(algo)).save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip")
    with pytest.raises(ValueError, match=r"model\.set_env\(env\)"):
        loaded.learn(32)
    loaded.set_env(env)
    loaded.learn(32)
    assert loaded.num_timesteps >= 32 and loaded._n_updates == 1


@pytest.mark.parametrize("algo", ALGOS)
def test_2x2_box_actions_are_flattened_as_sb3_does(algo):
    """A (2, 2) Box action: the batch's log-probabilities equal SB3's evaluate_actions on the flattened actions
    and, before the update, the log-probabilities recorded while acting; the per-sample scores sum to the gradient
    of the summed log-probabilities; the update moves the policy; predict gives (2, 2) actions."""
    env = make_vec_env(Box2x2ActionEnv, n_envs=2, seed=0, env_kwargs={"horizon": 8, "terminate": False})
    model = algo("MlpPolicy", env, **_small(algo))
    original_train, checked = model.train, []

    def train():
        samples = model.rollout_buffer.result
        assert samples.actions.shape[1:] == (2, 2)
        flat = samples.actions.reshape(samples.n_samples, 4)
        log_prob = model._log_prob(samples.observations, samples.actions)
        _, sb3_log_prob, _ = model.policy.evaluate_actions(samples.observations, flat)
        np.testing.assert_allclose(log_prob.detach().numpy(), sb3_log_prob.detach().numpy(), rtol=1e-6)
        np.testing.assert_allclose(log_prob.detach().numpy(), samples.old_log_prob.numpy(), rtol=1e-5, atol=1e-5)
        total = th.autograd.grad(log_prob.sum(), model.actor_params)
        np.testing.assert_allclose(
            model._scores(samples).sum(0).numpy(), th.cat([g.flatten() for g in total]).numpy(), rtol=1e-4, atol=1e-5
        )
        checked.append(True)
        original_train()

    model.train = train
    before = th.cat([p.detach().flatten() for p in model.actor_params])
    model.learn(64)
    assert checked
    assert not th.equal(before, th.cat([p.detach().flatten() for p in model.actor_params]))
    action, _ = model.predict(env.reset())
    assert action.shape == (2, 2, 2)


# ------------------------------------------------------------------ schedules of every step size
def _record_train(model, record):
    """Wrap train() to record, after each update, the progress it ran at and what it used."""
    original = model.train

    def train():
        progress = model._current_progress_remaining
        original()
        record.append((progress, dict(model.logger.name_to_value), model.policy.optimizer.param_groups[0]["lr"]))

    model.train = train


def _expected(schedule, progress):
    with warnings.catch_warnings():  # SB3 2.x deprecates get_schedule_fn for FloatSchedule (the same values)
        warnings.simplefilter("ignore", UserWarning)
        via_get_schedule_fn = get_schedule_fn(schedule)(progress)
    assert via_get_schedule_fn == FloatSchedule(schedule)(progress)
    return via_get_schedule_fn


@pytest.mark.parametrize(("algo", "name", "module"), [(TRPO, "target_kl", trpo_module), (NAC, "epsilon", nac_module)])
def test_a_linear_schedule_sets_the_kl_bound_and_the_critic_learning_rate_of_each_update(
    algo, name, module, monkeypatch
):
    """TRPO's target_kl and NAC's epsilon (and the critic's learning rate) follow SB3 schedules: the KL bound that
    each update hands to the natural step (and TRPO's line search) is the schedule at that update's
    progress_remaining, as SB3's get_schedule_fn gives it, and is logged; NAC's step then takes about that KL."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        kl_bound = get_linear_fn(0.02, 0.002, 1.0)
    lr = LinearSchedule(1e-3, 1e-4, 1.0)
    used = []
    real_step_size = module.natural_step_size
    monkeypatch.setattr(
        module, "natural_step_size", lambda d, fd, max_kl: used.append(max_kl) or real_step_size(d, fd, max_kl)
    )
    if algo is TRPO:
        real_search = module.kl_line_search
        monkeypatch.setattr(module, "kl_line_search", lambda *a, **k: used.append(a[3]) or real_search(*a, **k))
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    model = algo("MlpPolicy", env, learning_rate=lr, **{name: kl_bound}, **_small(algo))
    record = []
    _record_train(model, record)
    model.learn(32 * 5)
    progress = [p for p, _, _ in record]
    assert len(progress) == 5 and progress[0] == pytest.approx(0.8) and progress[-1] == 0.0
    per_update = 2 if algo is TRPO else 1
    assert used == [_expected(kl_bound, p) for p in progress for _ in range(per_update)]
    assert [logged[f"train/{name}"] for _, logged, _ in record] == [_expected(kl_bound, p) for p in progress]
    assert [rate for _, _, rate in record] == [_expected(lr, p) for p in progress]
    assert [logged["train/learning_rate"] for _, logged, _ in record] == [_expected(lr, p) for p in progress]
    if algo is NAC:  # the quadratic model of the KL: the step taken is about the bound (falls 10x over the run)
        ratios = [logged["train/kl"] / _expected(kl_bound, p) for p, logged, _ in record[:-1]]
        assert all(0.5 < r < 2.0 for r in ratios), ratios


@pytest.mark.parametrize("algo", [REINFORCE, GPOMDP])
def test_a_learning_rate_schedule_scales_each_gradient_step(algo):
    """REINFORCE and GPOMDP with SGD and a linear learning-rate schedule: each update moves the actor by exactly
    lr(progress_remaining) times the gradient estimate, lr as SB3's get_schedule_fn gives it."""
    lr = lambda progress: 0.01 * progress + 0.001  # noqa: E731 (a plain callable, as SB3 accepts)
    kwargs = _small(algo, learning_rate=lr, policy_kwargs={"net_arch": [8], "optimizer_class": th.optim.SGD})
    model = algo("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1, seed=0), **kwargs)
    steps = []
    original = model.train

    def train():
        progress = model._current_progress_remaining
        gradient = model.gradient_estimate(model.rollout_buffer.result).float()
        before = th.cat([p.detach().flatten() for p in model.actor_params])
        original()
        after = th.cat([p.detach().flatten() for p in model.actor_params])
        steps.append((progress, gradient, after - before))

    model.train = train
    model.learn(2 * 200 * 3)
    assert len(steps) == 3
    for progress, gradient, moved in steps:
        np.testing.assert_allclose(moved.numpy(), _expected(lr, progress) * gradient.numpy(), rtol=1e-4, atol=1e-7)
        assert float(gradient.norm()) > 0
    assert steps[0][0] > steps[-1][0]


def test_a_schedule_that_turns_negative_is_refused_at_that_update():
    model = NAC("MlpPolicy", "Pendulum-v1", epsilon=lambda progress: progress - 0.5, **_small(NAC))
    with pytest.raises(ValueError, match=r"schedule of epsilon gave -0\.\d+ at progress_remaining"):
        model.learn(32 * 4)
    with pytest.raises(ValueError, match="target_kl must be positive"):
        TRPO("MlpPolicy", "Pendulum-v1", target_kl=0.0)
    with pytest.raises(TypeError, match="epsilon must be a positive number or a schedule"):
        NAC("MlpPolicy", "Pendulum-v1", epsilon="0.01")
