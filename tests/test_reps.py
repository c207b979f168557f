"""REPS and RWR: the dual against brute force, KL and entropy bounds as properties, known optima."""

import inspect

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_policysearch import search
from sb3_policysearch.search import DiagGaussian, Gaussian
from sb3_policysearch.search.duals import interpolate_to_bounds, reps_dual, solve_reps_dual

#: the plain optimizers that take generation_offsets (from the registry)
WITH_GENERATION_OFFSETS = sorted(
    name
    for name, cls in search.REGISTRY.items()
    if not cls.contextual and "generation_offsets" in inspect.signature(cls.__init__).parameters
)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(3, 60), seed=st.integers(0, 10_000), epsilon=st.floats(0.05, 2.0), scale=st.floats(1e-3, 1e4))
def test_reps_dual_optimum_matches_grid_search(n, seed, epsilon, scale):
    rng = np.random.default_rng(seed)
    r = scale * rng.standard_normal(n)
    r0 = r.copy()
    sol = solve_reps_dual(r, epsilon)
    np.testing.assert_array_equal(r, r0)  # the caller's array is untouched
    grid = np.exp(np.linspace(np.log(1e-6 * scale), np.log(1e6 * scale), 4001))
    g = np.array([reps_dual(eta, r, epsilon)[0] for eta in grid])
    g_star = reps_dual(sol.eta, r, epsilon)[0]
    assert g_star <= g.min() + 1e-9 * max(1.0, abs(g.min()))
    # the optimum is interior (KL bound active) or at the greedy limit with KL below the bound
    assert sol.kl <= epsilon * (1 + 1e-6)
    if sol.kl < epsilon * (1 - 1e-6):
        assert sol.eta <= 1e-7 * scale * 10


def test_reps_dual_gradient_is_epsilon_minus_kl():
    rng = np.random.default_rng(0)
    r = rng.standard_normal(20)
    for eta in (0.1, 1.0, 5.0):
        _, grad = reps_dual(eta, r, 0.3)
        h = 1e-6 * eta
        numeric = (reps_dual(eta + h, r, 0.3)[0] - reps_dual(eta - h, r, 0.3)[0]) / (2 * h)
        assert grad == pytest.approx(numeric, rel=1e-5, abs=1e-8)


def test_reps_weights_are_scale_and_shift_free():
    rng = np.random.default_rng(1)
    r = rng.standard_normal(30)
    a = solve_reps_dual(r, 0.5)
    b = solve_reps_dual(1e5 * r - 3e7, 0.5, eta_init=123.0)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-6, atol=1e-12)
    assert b.eta == pytest.approx(1e5 * a.eta, rel=1e-6)
    assert a.kl == pytest.approx(0.5, rel=1e-6)


def random_problem(draw_seed, d, diagonal):
    rng = np.random.default_rng(draw_seed)
    mean = rng.standard_normal(d)
    if diagonal:
        old = DiagGaussian(mean, np.exp(0.5 * rng.standard_normal(d)))
    else:
        a = rng.standard_normal((d, d))
        old = Gaussian(mean, cov=a @ a.T / d + 0.1 * np.eye(d))
    hess = rng.standard_normal((d, d))
    opt_point = rng.standard_normal(d) * 3
    return rng, old, lambda x: -np.sum(((x - opt_point) @ hess) ** 2, axis=1)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    d=st.integers(1, 6),
    diagonal=st.booleans(),
    epsilon=st.floats(0.01, 2.0),
    entropy_loss=st.one_of(st.none(), st.floats(0.0, 1.0)),
    n_reuse=st.integers(0, 2),
)
def test_reps_update_respects_kl_and_entropy_bounds(seed, d, diagonal, epsilon, entropy_loss, n_reuse):
    rng, old, f = random_problem(seed, d, diagonal)
    opt = search.make(
        "reps",
        d,
        seed=seed,
        diagonal=diagonal,
        epsilon=epsilon,
        entropy_loss=entropy_loss,
        n_reuse=n_reuse,
        population_size=max(4, 2 * d),
    )
    opt.dist = old.copy()
    for _ in range(3):
        before = opt.dist.copy()
        x = opt.ask()
        stats = opt.tell(x, f(x) + rng.standard_normal(len(x)))
        assert opt.dist.kl(before) <= epsilon * (1 + 1e-3)
        assert stats["kl"] == pytest.approx(opt.dist.kl(before))
        if entropy_loss is not None:
            assert opt.dist.entropy() >= before.entropy() - entropy_loss - 1e-9


def test_projection_takes_the_largest_feasible_steps():
    old = Gaussian(np.zeros(2), cov=np.eye(2))
    new = Gaussian(np.array([3.0, 0.0]), cov=0.01 * np.eye(2))
    taken, t_mean, t_cov = interpolate_to_bounds(old, new, epsilon=0.2, gamma=0.5)
    assert 0 < t_mean < 1 and 0 < t_cov < 1
    assert taken.kl(old) <= 0.2 and taken.entropy() >= old.entropy() - 0.5
    # both bounds are active: the entropy stops the covariance, the KL the mean
    assert taken.kl(old) == pytest.approx(0.2, rel=1e-6)
    assert old.entropy() - taken.entropy() == pytest.approx(0.5, abs=1e-5)
    # the covariance step is the largest the entropy bound allows: a bit more breaks it
    more = Gaussian(taken.mean, cov=(1 - t_cov - 1e-4) * old.cov + (t_cov + 1e-4) * new.cov)
    assert more.entropy() < old.entropy() - 0.5


def test_binding_entropy_bound_does_not_stall_the_mean():
    """A fit that shrinks the covariance faster than the entropy bound allows still moves its mean fully."""
    old = Gaussian(np.zeros(3), cov=np.eye(3))
    new = Gaussian(np.array([0.3, 0.0, 0.0]), cov=0.01 * np.eye(3))
    taken, t_mean, t_cov = interpolate_to_bounds(old, new, epsilon=0.5, gamma=0.1)
    assert t_mean == 1.0 and t_cov < 0.1
    np.testing.assert_allclose(taken.mean, new.mean)
    assert taken.kl(old) <= 0.5


@pytest.mark.parametrize("kwargs", [{}, {"diagonal": True}, {"n_reuse": 0}])
def test_reps_reaches_optimum_of_quadratic(kwargs):
    d = 5
    rng = np.random.default_rng(0)
    optimum = rng.uniform(-2, 2, d)
    opt = search.make("reps", d, sigma=1.0, seed=0, **kwargs)
    for _ in range(600):
        x = opt.ask()
        opt.tell(x, -np.sum(np.logspace(0, 1, d) * (x - optimum) ** 2, axis=1))
    assert np.linalg.norm(opt.mean - optimum) < 1e-3


def test_reps_without_entropy_bound_collapses_early():
    """The lecture's warning, measured: without the entropy bound the variance shrinks too fast."""
    d = 10
    results = {}
    for gamma in (None, 0.3):
        opt = search.make("reps", d, mean=np.ones(d), sigma=1.0, seed=1, entropy_loss=gamma)
        for _ in range(300):
            x = opt.ask()
            opt.tell(x, -np.sum(x**2, axis=1))
        results[gamma] = float(np.sum(opt.mean**2))
    assert results[0.3] < 1e-6 < results[None]


def test_rwr_is_the_moment_projection_of_success_weights():
    opt = search.make("rwr", 3, sigma=1.0, seed=0, beta=4.0, extra_noise=0.0)
    x = opt.ask()
    r = -np.sum(x**2, axis=1)
    opt.tell(x, r)
    w = np.exp(4.0 * (r - r.max()) / (r.max() - r.min()))
    w /= w.sum()
    np.testing.assert_allclose(opt.mean, w @ x)
    diff = x - w @ x
    np.testing.assert_allclose(opt.cov, (diff * w[:, None]).T @ diff / (1 - w @ w), atol=1e-10)
    # invariant to the return scale
    other = search.make("rwr", 3, sigma=1.0, seed=0, beta=4.0, extra_noise=0.0)
    other.tell(other.ask(), 1e3 * r + 5)
    np.testing.assert_allclose(other.mean, opt.mean)


def test_rwr_reaches_optimum_of_quadratic():
    d = 4
    opt = search.make("rwr", d, mean=np.full(d, 2.0), sigma=1.0, seed=0)
    for _ in range(1500):
        x = opt.ask()
        opt.tell(x, -np.sum(x**2, axis=1))
    assert np.sum(opt.mean**2) < 1e-6


@pytest.mark.parametrize("name", WITH_GENERATION_OFFSETS)
def test_generation_offsets_compare_within_generations(name):
    """Common random numbers make returns comparable within a generation only: each generation here gets its own
    large random offset (its episode seeds' difficulty). With one value (REPS) / intercept (MORE) per generation
    the optimizer ignores the offsets and converges; pooling generations as if comparable does not."""
    d = 4
    optimum = np.linspace(-1, 1, d)
    results = {}
    for offsets in (True, False):
        opt = search.make(name, d, sigma=1.0, seed=0, generation_offsets=offsets)
        rng = np.random.default_rng(1)
        for _ in range(150):
            x = opt.ask()
            opt.tell(x, -np.sum((x - optimum) ** 2, axis=1) + 30.0 * rng.standard_normal())
        results[offsets] = float(np.sum((opt.mean - optimum) ** 2))
    assert results[True] < 1e-3 and results[False] > 10 * results[True]
