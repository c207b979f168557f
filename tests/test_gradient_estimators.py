"""Policy-gradient estimators against the exact gradient of a linear-Gaussian policy on a linear-quadratic system:
unbiased within a confidence interval, and the optimal baselines reduce the variance (measured, asserted)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_policysearch import GPOMDP, REINFORCE
from sb3_policysearch.common.gradient_estimators import gpomdp_gradient, per_sample_scores, reinforce_gradient
from tests.envs import Box2x2ActionEnv
from tests.linear_quadratic import GAMMA, HORIZON, LinearQuadratic, exact_gradient


def estimates(algo, n_batches, seed=0, **kwargs):
    env = make_vec_env(LinearQuadratic, n_envs=5, seed=seed)
    model = algo(
        "LinearGaussianPolicy",
        env,
        n_episodes=10,
        gamma=GAMMA,
        seed=seed,
        policy_kwargs={"log_std_init": -1.0},
        **kwargs,
    )
    with th.no_grad():  # a policy away from the optimum: W = [-1, -1], b = 0.5
        model.policy.action_net.weight.copy_(th.tensor([[-1.0, -1.0]]))
        model.policy.action_net.bias.fill_(0.5)
    out = []
    model.train = lambda: out.append(model.gradient_estimate(model.rollout_buffer.result).numpy())
    model.learn(10 * HORIZON * n_batches)
    return np.array(out), exact_gradient(model)


CASES = [
    (REINFORCE, "none"),
    (REINFORCE, "mean"),
    (REINFORCE, "optimal"),
    (REINFORCE, "value"),
    (GPOMDP, "none"),
    (GPOMDP, "optimal"),
    (GPOMDP, "value"),
]


@pytest.mark.parametrize(("algo", "baseline"), CASES)
def test_estimator_is_unbiased(algo, baseline):
    """The mean over 300 batches lies within 4 standard errors of the exact gradient in every coordinate (the
    baselines are leave-one-out: fitted on the same episodes, the optimal ones were 4-6 standard errors off).
    The value baselines use the untrained critic: any fixed function of the state is a valid baseline."""
    g, true = estimates(algo, 300, baseline=baseline)
    mean, se = g.mean(0), g.std(0, ddof=1) / np.sqrt(len(g))
    assert np.all(np.abs(mean - true) < 4 * se), (mean, true, se)
    assert np.linalg.norm(se) < 0.5 * np.linalg.norm(true)  # the interval is narrower than the gradient


def test_optimal_baselines_reduce_the_variance():
    """Total variance of the estimates (trace of their covariance), same rollouts' distribution: measured
    REINFORCE none 1.0 > mean > optimal; GPOMDP optimal < GPOMDP none < REINFORCE none."""
    var = {
        (a.__name__, b): estimates(a, 150, seed=1, baseline=b)[0].var(0, ddof=1).sum() for a, b in CASES if b != "value"
    }
    assert var["REINFORCE", "optimal"] < 0.7 * var["REINFORCE", "none"], var
    assert var["REINFORCE", "mean"] < var["REINFORCE", "none"], var
    assert var["GPOMDP", "optimal"] < 0.7 * var["GPOMDP", "none"], var
    assert var["GPOMDP", "none"] < var["REINFORCE", "none"], var


def test_incomplete_episodes_are_refused_with_a_clear_error():
    env = make_vec_env(LinearQuadratic, n_envs=1, seed=0)
    with pytest.raises(ValueError, match="complete episodes"):
        GPOMDP("LinearGaussianPolicy", env, n_episodes=None, baseline="optimal")
    model = GPOMDP("LinearGaussianPolicy", env, n_episodes=None, n_steps=7, baseline="value")
    model.learn(7)  # cut episodes are bootstrapped by the critic
    assert not bool(model.rollout_buffer.result.segment_complete.all())
    with pytest.raises(ValueError, match="complete episodes"):
        REINFORCE("LinearGaussianPolicy", env).gradient_estimate(model.rollout_buffer.result)


def _loop_reinforce(psi, returns, baseline):
    e = len(returns)
    g = np.zeros(psi.shape[1])
    for i in range(e):
        others = [j for j in range(e) if j != i]
        if baseline == "none":
            b = np.zeros(psi.shape[1])
        elif baseline == "mean":
            b = np.full(psi.shape[1], np.mean(returns[others]))
        else:
            b = np.array(
                [
                    sum(psi[j, h] ** 2 * returns[j] for j in others) / sum(psi[j, h] ** 2 for j in others)
                    for h in range(psi.shape[1])
                ]
            )
        g += psi[i] * (returns[i] - b)
    return g / e


def _loop_gpomdp(episodes, gamma, baseline):
    """episodes: list of (scores (T_e, P), rewards (T_e,)); Peters & Schaal's GPOMDP with leave-one-out b_t, every
    episode padded to the longest one's length with r = 0 and its score sum frozen (its absorbing state)."""
    p = episodes[0][0].shape[1]
    horizon = max(len(r) for _, r in episodes)

    def c_r(s, r, t):  # score sum up to t and discounted reward at t, in the padded episode
        return s[: t + 1].sum(0), (gamma**t * r[t] if t < len(r) else 0.0)

    g = np.zeros(p)
    for i, (s_i, r_i) in enumerate(episodes):
        for t in range(horizon):
            c, term = c_r(s_i, r_i, t)
            if baseline == "none":
                b = np.zeros(p)
            else:
                others = [c_r(s, r, t) for j, (s, r) in enumerate(episodes) if j != i]
                b = sum(cc**2 * rr for cc, rr in others) / sum(cc**2 for cc, _ in others)
            g += c * (term - b)
    return g / len(episodes)


def test_gpomdp_computes_in_float64():
    """Leave-one-out sums are totals minus the sample: in float32 a dominant episode leaves the others' share
    below the resolution (found in review: 0.3331 in float32 against the exact 0.6664)."""
    args = (th.arange(3), th.zeros(3, dtype=th.long))
    scores, rewards = th.tensor([[1.0], [2e-4], [2e-4]]), th.tensor([1.0, -1.0, -1.0])
    expected = _loop_gpomdp(
        [(scores[i : i + 1].double().numpy(), rewards[i : i + 1].double().numpy()) for i in range(3)], 1.0, "optimal"
    )
    got = gpomdp_gradient(scores.float(), *args, rewards.float(), th.ones(3), 3, "optimal")
    assert got.dtype == th.float64
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-6)


def test_gpomdp_is_unbiased_when_episodes_end_early():
    """A survival task in closed form: each step a Bernoulli policy ``p = sigmoid(theta)`` continues (action 1) or
    ends the episode (action 0), a reward of 1 per step taken, horizon 4. ``J = sum_t gamma^t p^t``, so ``dJ/dtheta =
    sum_t t gamma^t p^t (1 - p)``. The optimal baseline over the episodes still alive at ``t`` equals ``gamma^t``
    and cancels every alive sample's term: that estimator was exactly 0. Padding the ended episodes to the horizon
    (their absorbing state) keeps it unbiased: the mean over 400 batches of 50 episodes lies within 4 standard
    errors of the exact gradient."""
    rng = np.random.default_rng(0)
    theta, gamma, horizon, n_episodes, n_batches = 0.7, 0.9, 4, 50, 400
    p = 1.0 / (1.0 + np.exp(-theta))
    exact = sum(t * gamma**t * p**t * (1 - p) for t in range(horizon))
    estimates = []
    for _ in range(n_batches):
        scores, segment, timesteps = [], [], []
        for e in range(n_episodes):
            for t in range(horizon):
                go_on = rng.random() < p
                scores.append(1 - p if go_on else -p)  # d log pi(a) / d theta of a Bernoulli(sigmoid(theta))
                segment.append(e)
                timesteps.append(t)
                if not go_on:
                    break
        timesteps_t = th.as_tensor(timesteps)
        estimates.append(
            float(
                gpomdp_gradient(
                    th.as_tensor(scores, dtype=th.float64)[:, None],
                    th.as_tensor(segment),
                    timesteps_t,
                    th.ones(len(scores), dtype=th.float64),
                    gamma ** timesteps_t.double(),
                    n_episodes,
                    "optimal",
                )[0]
            )
        )
    mean, se = np.mean(estimates), np.std(estimates, ddof=1) / np.sqrt(n_batches)
    assert abs(mean - exact) < 4 * se, (mean, exact, se)
    assert se < 0.1 * exact  # the interval excludes 0: the alive-only estimator would fail


@pytest.mark.parametrize("baseline", ["none", "mean", "optimal"])
def test_reinforce_estimator_equals_its_loop_form(baseline):
    rng = np.random.default_rng(0)
    lengths = [3, 5, 2, 4]
    scores = rng.normal(size=(sum(lengths), 3))
    segment = np.repeat(np.arange(4), lengths)
    returns = rng.normal(size=4) * 10
    psi = np.stack([scores[segment == e].sum(0) for e in range(4)])
    got = reinforce_gradient(th.as_tensor(scores), th.as_tensor(segment), th.as_tensor(returns), baseline)
    np.testing.assert_allclose(got.numpy(), _loop_reinforce(psi, returns, baseline), rtol=1e-10)


@pytest.mark.parametrize("baseline", ["none", "optimal"])
def test_gpomdp_estimator_equals_its_loop_form(baseline):
    rng = np.random.default_rng(1)
    lengths, gamma = [3, 5, 2, 4], 0.9
    episodes = [(rng.normal(size=(n, 3)), rng.normal(size=n)) for n in lengths]
    scores = np.concatenate([s for s, _ in episodes])
    rewards = np.concatenate([r for _, r in episodes])
    timesteps = np.concatenate([np.arange(n) for n in lengths])
    segment = np.repeat(np.arange(4), lengths)
    got = gpomdp_gradient(
        th.as_tensor(scores),
        th.as_tensor(segment),
        th.as_tensor(timesteps),
        th.as_tensor(rewards),
        th.as_tensor(gamma**timesteps),
        4,
        baseline,
    )
    np.testing.assert_allclose(got.numpy(), _loop_gpomdp(episodes, gamma, baseline), rtol=1e-10)


def test_leave_one_out_baseline_survives_a_dominant_episode():
    """One episode's score dwarfs the others': REINFORCE's leave-one-out sums are formed without cancellation
    (subtracting the episode from the full sum gave -3e15 here; exact: -600), and GPOMDP's, which subtracts, falls
    back to a zero baseline where the others carry a negligible share instead of exploding."""
    scores = th.tensor([[1.0], [1e-9], [2e-9]], dtype=th.float64)
    returns = th.tensor([0.0, 1e3, 2e3], dtype=th.float64)
    got = reinforce_gradient(scores, th.arange(3), returns, "optimal")
    expected = _loop_reinforce(scores.numpy(), returns.numpy(), "optimal")  # direct sums over the others
    assert abs(float(got[0])) < 1e4
    assert float(got[0]) == pytest.approx(float(expected[0]), rel=1e-6)
    c = gpomdp_gradient(
        scores, th.arange(3), th.zeros(3, dtype=th.long), returns, th.ones(3, dtype=th.float64), 3, "optimal"
    )
    assert abs(float(c[0])) < 1e4


# ------------------------------------------------------------------ per-sample scores on SB3's other spaces
class _DictWithDiscreteEnv(gym.Env):
    """A Dict observation with a Discrete entry (one-hot encoded by SB3) and a Box entry; Box actions; reward for
    an action near the Box entry's first coordinate; episodes of 6 steps."""

    observation_space = spaces.Dict({"cell": spaces.Discrete(4), "vec": spaces.Box(-1, 1, (2,), np.float32)})
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        self.last = {
            "cell": int(self.np_random.integers(4)),
            "vec": self.np_random.uniform(-1, 1, 2).astype(np.float32),
        }
        return self.last

    def step(self, action):
        reward = -float((np.asarray(action).reshape(-1)[0] - self.last["vec"][0]) ** 2)
        self.t += 1
        return self._obs(), reward, self.t >= 6, False, {}


def _multi_discrete_identity():
    return IdentityEnv(space=spaces.MultiDiscrete([3, 4]), ep_length=6)


SPACE_ENVS = {
    "discrete_obs": lambda: IdentityEnv(10, ep_length=6),
    "multidiscrete_obs": _multi_discrete_identity,
    "dict_with_discrete": _DictWithDiscreteEnv,
    "box_2x2_action": Box2x2ActionEnv,
}


def _loop_scores(policy, params, obs, actions):
    """grad log pi(a_i | s_i) one sample at a time, through SB3's own evaluate_actions (Box actions given as SB3's
    rollout buffer stores them: flattened)."""
    rows = []
    for i in range(actions.shape[0]):
        one_obs = {k: v[i : i + 1] for k, v in obs.items()} if isinstance(obs, dict) else obs[i : i + 1]
        one_action = actions[i : i + 1]
        if isinstance(policy.action_space, spaces.Box):
            one_action = one_action.reshape(1, -1)
        _, log_prob, _ = policy.evaluate_actions(one_obs, one_action)
        grads = th.autograd.grad(log_prob.sum(), params, allow_unused=True)
        rows.append(
            th.cat([(th.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, params, strict=True)])
        )
    return th.stack(rows).double()


@pytest.mark.parametrize("env_name", list(SPACE_ENVS))
@pytest.mark.parametrize("algo", [REINFORCE, GPOMDP])
def test_scores_and_the_update_on_discrete_observations_and_2x2_actions(algo, env_name):
    """Discrete, MultiDiscrete and Dict-with-Discrete observations (SB3 one-hot encodes them: vmap cannot, so they
    are preprocessed outside it) and a (2, 2) Box action (flattened per sample, as SB3 does): the per-sample scores
    equal a loop of SB3's evaluate_actions, the estimate train() steps along equals the estimator applied to the
    loop's scores, and training runs and moves the policy."""
    env = make_vec_env(SPACE_ENVS[env_name], n_envs=2, seed=0)
    policy = "MultiInputPolicy" if env_name == "dict_with_discrete" else "MlpPolicy"
    model = algo(policy, env, n_episodes=4, seed=0, policy_kwargs={"net_arch": [8]})
    checked = []
    original_train = model.train

    def train():
        samples = model.rollout_buffer.result
        loop = _loop_scores(model.policy, model.actor_params, samples.observations, samples.actions)
        scores = model._scores(samples)
        np.testing.assert_allclose(scores.numpy(), loop.numpy(), rtol=1e-5, atol=1e-6)
        if algo is REINFORCE:
            expected = reinforce_gradient(loop, samples.segment, samples.segment_returns.double(), model.baseline)
        else:
            expected = gpomdp_gradient(
                loop,
                samples.segment,
                samples.timesteps,
                samples.rewards.double(),
                samples.discounts.double(),
                samples.n_segments,
                model.baseline,
            )
        got = model.gradient_estimate(samples)
        np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=1e-4, atol=1e-6)
        assert float(got.norm()) > 0
        checked.append(True)
        original_train()

    model.train = train
    before = th.cat([p.detach().flatten() for p in model.actor_params])
    model.learn(48)
    assert len(checked) >= 2
    assert not th.equal(before, th.cat([p.detach().flatten() for p in model.actor_params]))


def test_scores_of_a_one_hot_softmax_policy_are_the_closed_form():
    """Discrete(10) observations one-hot encoded, a linear softmax policy (net_arch=[]): the score of (s, a) is
    (e_a - pi(.|s)) x' for the weights and e_a - pi(.|s) for the bias, x = onehot(s)."""
    env = IdentityEnv(10)
    policy = ActorCriticPolicy(env.observation_space, env.action_space, lambda _: 1e-3, net_arch=[])
    with th.no_grad():
        policy.action_net.weight.normal_(0, 0.5)
    params = [policy.action_net.weight, policy.action_net.bias]
    obs = th.tensor([0, 3, 3, 9, 5])
    actions = th.tensor([1, 3, 0, 9, 2])
    scores = per_sample_scores(policy, params, obs, actions, discrete=True)
    x = th.nn.functional.one_hot(obs, 10).float()
    with th.no_grad():
        pi = th.softmax(x @ policy.action_net.weight.T + policy.action_net.bias, dim=1)
    residual = th.nn.functional.one_hot(actions, 10).float() - pi
    expected = th.cat([(residual[:, :, None] * x[:, None, :]).reshape(5, -1), residual], dim=1)
    np.testing.assert_allclose(scores.numpy(), expected.numpy(), rtol=1e-5, atol=1e-7)
    assert policy.observation_space == env.observation_space  # the space swapped for the vmapped pass is restored
