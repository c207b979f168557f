"""Contextual REPS: the dual, the expected-KL and entropy bounds, and the gain over plain REPS."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_policysearch import search
from sb3_policysearch.search.contextual import contextual_reps_dual


def contextual_quadratic(seed, d, k):
    rng = np.random.default_rng(seed)
    gain, bias = rng.standard_normal((d, k)), rng.standard_normal(d)
    return rng, lambda th, c: -np.sum((th - (c @ gain.T + bias)) ** 2, axis=1)


def test_contextual_dual_gradient():
    rng = np.random.default_rng(0)
    r, phi = rng.standard_normal(30), np.concatenate([np.ones((30, 1)), rng.standard_normal((30, 2))], axis=1)
    x = np.array([np.log(0.7), 0.1, -0.3, 0.2])
    _, grad = contextual_reps_dual(x, r, phi, 0.4)
    for i in range(4):
        h = np.zeros(4)
        h[i] = 1e-6
        numeric = (contextual_reps_dual(x + h, r, phi, 0.4)[0] - contextual_reps_dual(x - h, r, phi, 0.4)[0]) / 2e-6
        assert grad[i] == pytest.approx(numeric, rel=1e-5, abs=1e-7)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    d=st.integers(1, 4),
    k=st.integers(1, 3),
    epsilon=st.floats(0.05, 1.0),
    gamma=st.one_of(st.none(), st.floats(0.0, 0.5)),
)
def test_contextual_reps_respects_expected_kl_and_entropy_bounds(seed, d, k, epsilon, gamma):
    rng, f = contextual_quadratic(seed, d, k)
    opt = search.make("contextual_reps", d, context_dim=k, seed=seed, epsilon=epsilon, entropy_loss=gamma)
    for _ in range(3):
        before = search.ContextualGaussian(opt.gain, chol=opt.dist.chol.copy())
        c = rng.uniform(-1, 1, (opt.population_size, k))
        th = opt.ask(contexts=c)
        stats = opt.tell(th, f(th, c), c)
        assert opt.dist.expected_kl(before, c) <= epsilon * (1 + 1e-3)
        assert stats["kl"] == pytest.approx(opt.dist.expected_kl(before, c))
        if gamma is not None:
            assert opt.dist.entropy() >= before.entropy() - gamma - 1e-9


def test_contextual_beats_plain_on_a_contextual_quadratic():
    d, k = 3, 2
    rng, f = contextual_quadratic(0, d, k)
    ctx = search.make("contextual_reps", d, context_dim=k, seed=0)
    plain = search.make("reps", d, seed=0)
    for _ in range(300):
        c = rng.uniform(-1, 1, (ctx.population_size, k))
        th = ctx.ask(contexts=c)
        ctx.tell(th, f(th, c), c)
        c = rng.uniform(-1, 1, (plain.population_size, k))
        th = plain.ask()
        plain.tell(th, f(th, c))
    test_c = rng.uniform(-1, 1, (2000, k))
    contextual_return = np.mean(f(ctx.mean_for(test_c), test_c))
    plain_return = np.mean(f(np.tile(plain.mean, (2000, 1)), test_c))
    assert contextual_return > -1e-6  # the contextual optimum theta*(c) = W c + b is found
    assert plain_return < -0.1  # the best single theta loses the context-dependent part


def test_contextual_state_round_trip_and_errors():
    rng, f = contextual_quadratic(1, 2, 1)
    a = search.make("contextual_reps", 2, context_dim=1, seed=3)
    for _ in range(3):
        c = rng.uniform(-1, 1, (a.population_size, 1))
        th = a.ask(contexts=c)
        a.tell(th, f(th, c), c)
    b = search.make("contextual_reps", 2, context_dim=1, seed=7)
    b.load_state_dict(a.state_dict())
    c = rng.uniform(-1, 1, (a.population_size, 1))
    np.testing.assert_array_equal(a.ask(contexts=c), b.ask(contexts=c))
    with pytest.raises(ValueError, match="is contextual: pass contexts"):
        a.ask()
    a.set_mean(np.array([1.0, -2.0]))
    np.testing.assert_allclose(a.mean_for(np.array([[0.3], [-5.0]])), [[1.0, -2.0], [1.0, -2.0]])
    with pytest.raises(ValueError, match="contexts must be finite with shape"):
        a.tell(th, f(th, c), c[:3])


def test_quadratic_value_baseline_also_solves_the_contextual_quadratic():
    d, k = 2, 1
    rng, f = contextual_quadratic(3, d, k)
    opt = search.make("contextual_reps", d, context_dim=k, seed=0, value_features="quadratic")
    for _ in range(400):
        c = rng.uniform(-1, 1, (opt.population_size, k))
        th = opt.ask(contexts=c)
        opt.tell(th, f(th, c), c)
    test_c = rng.uniform(-1, 1, (500, k))
    assert np.mean(f(opt.mean_for(test_c), test_c)) > -1e-3
    with pytest.raises(ValueError, match="value_features"):
        search.make("contextual_reps", d, context_dim=k, value_features="cubic")
