"""PI2-CMA: the cost weighting, one update against its closed form, convergence with the low-pass filter."""

import numpy as np
import pytest

from sb3_policysearch import search
from sb3_policysearch.search.utils import exponential_weights as pi2_weights


def test_weights_are_the_exponentiated_normalised_costs():
    returns = np.array([-3.0, -1.0, -2.0, -5.0])
    p = pi2_weights(returns, 10.0)
    costs = -returns
    expected = np.exp(-10.0 * (costs - costs.min()) / (costs.max() - costs.min()))
    np.testing.assert_allclose(p, expected / expected.sum())
    np.testing.assert_allclose(pi2_weights(np.full(3, 2.0), 10.0), 1 / 3)


def test_one_update_is_the_weighted_average_and_the_covariance_around_the_old_mean():
    opt = search.make("pi2cma", 3, mean=np.ones(3), sigma=0.5, seed=0, cov_learning_rate=0.3)
    old_mean, old_cov = opt.mean, opt.cov
    x = opt.ask()
    r = -np.sum(x**2, axis=1)
    opt.tell(x, r)
    p = pi2_weights(r, 10.0)
    np.testing.assert_allclose(opt.mean, p @ x)
    around_old = ((x - old_mean) * p[:, None]).T @ (x - old_mean)
    np.testing.assert_allclose(opt.cov, 0.7 * old_cov + 0.3 * around_old, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(("rate", "converges"), [(0.2, True), (1.0, False)])
def test_the_low_pass_filter_is_what_keeps_it_from_collapsing(rate, converges):
    """Measured on a 10-d sphere from f = 2.5: the unfiltered 2012 update stalls near f = 1.5 with a collapsed
    covariance; the filtered one reaches 1e-8."""
    d = 10
    opt = search.make("pi2cma", d, mean=np.full(d, 0.5), sigma=0.5, seed=0, cov_learning_rate=rate)
    for _ in range(400):
        x = opt.ask()
        opt.tell(x, -np.sum(x**2, axis=1))
    value = float(np.sum(opt.mean**2))
    assert (value < 1e-8) is converges
    if not converges:
        assert value > 0.1 and float(np.sqrt(np.diag(opt.cov)).max()) < 1e-4


def _reference_per_step_weights(step_rewards, h):
    """Stulp & Sigaud 2012, Algorithm 1, written out with loops: S_ik = sum_{j>=i} c_jk, P_ik from S_i, then the
    per-step updates averaged with weights (N - i)."""
    k_count, n_steps = step_rewards.shape
    costs = -step_rewards
    total = np.zeros(k_count)
    for i in range(n_steps):
        s = np.array([costs[k, i:].sum() for k in range(k_count)])
        e = np.exp(-h * (s - s.min()) / (s.max() - s.min())) if s.max() > s.min() else np.ones(k_count)
        total += (n_steps - i) * e / e.sum()
    return total / sum(n_steps - i for i in range(n_steps))


def test_per_time_step_weights_follow_the_cost_to_go():
    rng = np.random.default_rng(0)
    step_rewards = rng.normal(size=(7, 12))
    step_rewards[2, 8:] = 0.0  # an episode that ended early
    opt = search.make("pi2cma", 3, seed=0)
    p = opt.candidate_weights(step_rewards.sum(axis=1), step_rewards)
    np.testing.assert_allclose(p, _reference_per_step_weights(step_rewards, 10.0), rtol=1e-12)
    assert not np.allclose(p, pi2_weights(step_rewards.sum(axis=1), 10.0))  # not the episodic weighting
    # rewards at the last step only: every step sees the total cost, the episodic weighting
    terminal = np.zeros((7, 12))
    terminal[:, -1] = rng.normal(size=7)
    np.testing.assert_allclose(opt.candidate_weights(terminal.sum(axis=1), terminal), pi2_weights(terminal[:, -1], 10))


def test_tell_with_step_rewards_updates_with_the_per_step_weights_and_checks_them():
    opt = search.make("pi2cma", 3, mean=np.ones(3), sigma=0.5, seed=0)
    x = opt.ask()
    rewards = np.random.default_rng(1).normal(size=(len(x), 5))
    opt.tell(x, rewards.sum(axis=1), step_rewards=rewards)
    np.testing.assert_allclose(opt.mean, _reference_per_step_weights(rewards, 10.0) @ x, rtol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        opt.tell(x, rewards.sum(axis=1), step_rewards=rewards[:-1])
    with pytest.raises(ValueError, match="sum to the returns"):
        opt.tell(x, rewards.sum(axis=1) + 1.0, step_rewards=rewards)
    bad = rewards.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        opt.tell(x, rewards.sum(axis=1), step_rewards=bad)


def test_the_engine_hands_over_each_episodes_reward_sequence():
    """InvertedPendulum pays 1 per step alive: each candidate's row is the mean over its two episodes of ones up
    to the episode's end, zeros after, and sums to its return; the lengths are the episodes' own."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_policysearch import PI2CMA

    model = PI2CMA("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=3, seed=0), n_episodes=2, seed=0)
    seen = {}
    tell = model.search.tell

    def spy(thetas, returns, contexts=None, *, step_rewards=None):
        seen.update(returns=returns.copy(), step_rewards=step_rewards.copy())
        return tell(thetas, returns, contexts, step_rewards=step_rewards)

    model.search.tell = spy
    model.learn(1)  # one generation
    rows, returns = seen["step_rewards"], seen["returns"]
    assert rows.shape[0] == model.search.population_size
    np.testing.assert_allclose(rows.sum(axis=1), returns)
    assert set(np.unique(rows)) <= {0.0, 0.5, 1.0} and np.all(np.diff(rows, axis=1) <= 0)
    lengths = [int(ep["l"]) for ep in model.ep_info_buffer]
    assert len(lengths) == 2 * rows.shape[0] and rows.shape[1] == max(lengths)
    # every step of every episode, once, halved (v5 pays 0 on the step that terminates the episode)
    assert rows.sum() == pytest.approx((sum(lengths) - len(lengths)) / 2)


def test_per_basis_update_with_constant_activations_is_the_per_time_step_update():
    rewards = np.random.default_rng(2).normal(size=(10, 6))
    plain = search.make("pi2cma", 3, mean=np.ones(3), sigma=0.5, seed=0)
    basis = search.make("pi2cma", 3, mean=np.ones(3), sigma=0.5, seed=0)
    x = plain.ask()
    np.testing.assert_array_equal(x, basis.ask())
    plain.tell(x, rewards.sum(axis=1), step_rewards=rewards)
    basis.tell(x, rewards.sum(axis=1), step_rewards=rewards, activations=np.full((3, 4), 2.0))  # (padded to 6)
    np.testing.assert_allclose(basis.mean, plain.mean, rtol=1e-12)
    np.testing.assert_allclose(basis.cov, plain.cov, rtol=1e-12)
    with pytest.raises(ValueError, match="step_rewards too"):
        basis.tell(x, rewards.sum(axis=1), activations=np.ones((3, 6)))
    with pytest.raises(ValueError, match="shape"):
        basis.tell(x, rewards.sum(axis=1), step_rewards=rewards, activations=np.ones((2, 6)))


def test_per_basis_update_moves_each_parameter_with_the_steps_it_acts_on():
    """Parameter 0 acts in the first half of the episode, parameter 1 in the second. Candidate 0 does well early
    and badly late, candidate 1 the reverse: parameter 0 goes (almost) to candidate 0's value, parameter 1 to
    candidate 1's, where the per-time-step form mixes the two for both."""
    thetas = np.array([[1.0, 1.0], [-1.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
    rewards = np.zeros((4, 10))
    rewards[0, :5], rewards[0, 5:] = 1.0, -5.0  # (early: cost-to-go of the late part still counts)
    rewards[1, :5], rewards[1, 5:] = -5.0, 1.0
    rewards[2:, :] = -3.0
    activations = np.zeros((2, 10))
    activations[0, :5] = activations[1, 5:] = 1.0
    opt = search.make("pi2cma", 2, mean=np.zeros(2), sigma=1.0, seed=0, population_size=4)
    weights = opt.parameter_weights(rewards, activations)
    np.testing.assert_allclose(weights.sum(axis=0), 1.0)
    opt.tell(thetas, rewards.sum(axis=1), step_rewards=rewards, activations=activations)
    late = opt.mean[1]
    assert late < -0.9  # the late-acting parameter follows candidate 1, best on the late steps
    per_step = search.make("pi2cma", 2, mean=np.zeros(2), sigma=1.0, seed=0, population_size=4)
    per_step.tell(thetas, rewards.sum(axis=1), step_rewards=rewards)
    assert abs(per_step.mean[0] - per_step.mean[1]) < 1e-12 and opt.mean[0] > per_step.mean[0]


@pytest.mark.parametrize("per_basis", [True, False])
def test_the_engine_hands_a_primitives_activations_to_pi2(per_basis):
    from sb3_policysearch import PI2CMA

    model = PI2CMA(
        "DMPPolicy", "ViaPointReaching-v0", n_envs=2, seed=0, per_basis=per_basis, policy_kwargs=dict(n_basis=3)
    )
    seen = {}
    tell = model.search.tell

    def spy(thetas, returns, contexts=None, **kwargs):
        seen.update(kwargs)
        return tell(thetas, returns, contexts, **kwargs)

    model.search.tell = spy
    model.learn(1)
    assert ("activations" in seen) == per_basis
    if per_basis:
        activations = seen["activations"]
        assert activations.shape == (model.actor.dim, 100)
        policy = model.policy
        # weights: the basis function times the phase (one row per basis, per joint); the goal offsets: ones
        phase = np.exp(-policy.alpha_x * (np.arange(100) + 0.5) / 100)
        np.testing.assert_allclose(activations[: 3 * 5].reshape(5, 3, 100).sum(axis=1), np.tile(phase, (5, 1)))
        np.testing.assert_array_equal(activations[15:], 1.0)
