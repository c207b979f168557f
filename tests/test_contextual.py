"""Contextual REPS and MORE: the duals, the expected-KL and entropy bounds, and the gain over the plain forms."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_policysearch import search
from sb3_policysearch.search.duals import contextual_reps_dual, more_dual
from sb3_policysearch.search.surrogate import fit_contextual_quadratic, fit_quadratic

#: the contextual optimizers, and the plain ones with a contextual form, from the registry
CONTEXTUAL = sorted(name for name, cls in search.REGISTRY.items() if cls.contextual)
PLAIN_WITH_CONTEXTUAL_FORM = sorted(name.removeprefix("contextual_") for name in CONTEXTUAL)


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
def test_contextual_updates_respect_expected_kl_and_entropy_bounds(seed, d, k, epsilon, gamma):
    rng, f = contextual_quadratic(seed, d, k)
    name = ("contextual_reps", "contextual_more")[seed % 2]
    if name == "contextual_more":
        kwargs = {"entropy_loss": 0.1 if gamma is None else gamma, "adapt_entropy": gamma is None}
    else:
        kwargs = {"entropy_loss": gamma}
    opt = search.make(name, d, context_dim=k, seed=seed, epsilon=epsilon, **kwargs)
    for _ in range(3):
        before = search.ContextualGaussian(opt.gain, chol=opt.dist.chol.copy())
        c = rng.uniform(-1, 1, (opt.population_size, k))
        th = opt.ask(contexts=c)
        stats = opt.tell(th, f(th, c), c)
        assert opt.dist.expected_kl(before, c) <= epsilon * (1 + 1e-3)
        assert stats["kl"] == pytest.approx(opt.dist.expected_kl(before, c))
        bound = opt.entropy_loss  # MORE: the bound this update used (adapted by its R^2 rule)
        if bound is not None:
            assert opt.dist.entropy() >= before.entropy() - bound - 1e-9


@pytest.mark.parametrize("name", PLAIN_WITH_CONTEXTUAL_FORM)
def test_contextual_beats_plain_on_a_contextual_quadratic(name):
    d, k = 3, 2
    rng, f = contextual_quadratic(0, d, k)
    ctx = search.make(f"contextual_{name}", d, context_dim=k, seed=0)
    plain = search.make(name, d, seed=0)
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
    # the contextual optimum theta*(c) = W c + b is found (MORE: exactly, its model being exact)
    assert contextual_return > (-1e-12 if name == "more" else -1e-6)
    assert plain_return < -0.1  # the best single theta loses the context-dependent part


def test_quadratic_context_features_are_the_monomials_up_to_degree_two():
    c = np.array([[2.0, 3.0], [-1.0, 0.5]])
    np.testing.assert_array_equal(
        search.quadratic_context_features(c),
        [[1, 2, 3, 4, 6, 9], [1, -1, 0.5, 1, -0.5, 0.25]],
    )


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_quadratic_features_find_an_optimum_quadratic_in_the_context(name):
    """theta*(c) = A [c_i c_j] + W c + b: the mean M phi(c) with quadratic features finds it; with the default
    linear ones the best affine map keeps an error."""
    d, k = 2, 2
    rng = np.random.default_rng(1)
    curvature, gain, bias = rng.standard_normal((d, 3)), rng.standard_normal((d, k)), rng.standard_normal(d)

    def optimum(c):
        return search.quadratic_context_features(c)[:, 1 + k :] @ curvature.T + c @ gain.T + bias

    def f(th, c):
        return -np.sum((th - optimum(c)) ** 2, axis=1)

    returns = {}
    for features in (search.quadratic_context_features, search.default_context_features):
        opt = search.make(name, d, context_dim=k, seed=0, features=features)
        for _ in range(400):
            c = rng.uniform(-1, 1, (opt.population_size, k))
            th = opt.ask(contexts=c)
            opt.tell(th, f(th, c), c)
        test_c = rng.uniform(-1, 1, (2000, k))
        returns[features.__name__] = np.mean(f(opt.mean_for(test_c), test_c))
    assert returns["quadratic_context_features"] > -1e-4
    assert returns["default_context_features"] < -0.05


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_contextual_state_round_trip_and_errors(name):
    rng, f = contextual_quadratic(1, 2, 1)
    a = search.make(name, 2, context_dim=1, seed=3)
    for _ in range(3):
        c = rng.uniform(-1, 1, (a.population_size, 1))
        th = a.ask(contexts=c)
        a.tell(th, f(th, c), c)
    b = search.make(name, 2, context_dim=1, seed=7)
    b.load_state_dict(a.state_dict())
    for _ in range(2):  # the state continues exactly (pool, reused samples and the last model included)
        c = rng.uniform(-1, 1, (a.population_size, 1))
        th_a, th_b = a.ask(contexts=c), b.ask(contexts=c)
        np.testing.assert_array_equal(th_a, th_b)
        a.tell(th_a, f(th_a, c), c)
        b.tell(th_b, f(th_b, c), c)
    np.testing.assert_array_equal(a.gain, b.gain)
    with pytest.raises(ValueError, match=r"is contextual: pass ask\(\.\.\., contexts=\.\.\.\) of shape \(n, 1\)"):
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


def test_contextual_more_dual_is_the_mean_of_the_per_context_duals():
    rng = np.random.default_rng(4)
    a = rng.standard_normal((3, 3))
    quad, lins = -0.5 * a @ a.T, rng.standard_normal((5, 3))
    beta = 0.5 * 3 * (np.log(2 * np.pi) + 1) - 0.3
    g, grad = more_dual(2.0, 0.4, quad, lins, 0.5, beta)
    per_context = [more_dual(2.0, 0.4, quad, lin, 0.5, beta) for lin in lins]
    assert g == pytest.approx(np.mean([p[0] for p in per_context]), rel=1e-12)
    np.testing.assert_allclose(grad, np.mean([p[1] for p in per_context], axis=0), rtol=1e-12)


def test_contextual_surrogate_recovers_an_exact_model_and_group_intercepts():
    rng = np.random.default_rng(0)
    d, k, n = 3, 2, 120
    z, psi = rng.standard_normal((n, d)), rng.standard_normal((n, k))
    a = rng.standard_normal((d, d))
    quad, lin, cross = 0.5 * (a + a.T), rng.standard_normal(d), rng.standard_normal((d, k))
    y = np.einsum("ni,ij,nj->n", z, quad, z) + z @ lin + np.einsum("ni,ij,nj->n", z, cross, psi) + psi @ [1.0, -2.0]
    model = fit_contextual_quadratic(z, psi, y + 0.3, ridge=0.0)
    np.testing.assert_allclose(model.quad, quad, atol=1e-8)
    np.testing.assert_allclose(model.cross, cross, atol=1e-8)
    np.testing.assert_allclose(model(z, psi), y + 0.3, atol=1e-8)
    # one intercept per group: offsets that differ by group do not leak into the model of z
    groups = np.repeat(np.arange(12), 10)
    y_plain = np.einsum("ni,ij,nj->n", z, quad, z) + z @ lin
    shifted = fit_quadratic(z, y_plain + 5.0 * groups, ridge=0.0, groups=groups)
    np.testing.assert_allclose(shifted.quad, quad, atol=1e-8)
    leaky = fit_quadratic(z, y_plain + 5.0 * groups, ridge=0.0)
    assert np.abs(leaky.quad - quad).max() > 0.1


def test_cross_validated_ridge_interpolates_exact_data_and_smooths_noise():
    rng = np.random.default_rng(1)
    d, n = 4, 40  # 14 features + intercept from 40 samples
    z = rng.standard_normal((n, d))
    exact = z @ np.arange(1.0, d + 1)
    model = fit_quadratic(z, exact, ridge=None)
    np.testing.assert_allclose(model(z), exact, atol=1e-4)
    noise = rng.standard_normal(n)
    smooth, interpolating = fit_quadratic(z, noise, ridge=None), fit_quadratic(z, noise, ridge=0.0)
    z_new = rng.standard_normal((2000, d))
    # on pure noise the chosen ridge predicts unseen points far better than the unpenalised fit
    assert np.mean(smooth(z_new) ** 2) < 0.25 * np.mean(interpolating(z_new) ** 2)


def test_repeated_contexts_get_a_value_each():
    """With a free value per context, the REPS dual gives every context its own share of the weight mass:
    candidates compete only with those that played the same context."""
    rng = np.random.default_rng(2)
    groups = np.repeat(np.arange(4), 6)
    r = rng.standard_normal(24) + 10.0 * groups  # the context alone explains most of the return
    phi_v = np.eye(4)[groups]
    import scipy.optimize

    res = scipy.optimize.minimize(contextual_reps_dual, np.zeros(5), args=(r, phi_v, 0.5), jac=True, method="BFGS")
    eta, v = np.exp(res.x[0]), res.x[1:]
    z = (r - phi_v @ v) / eta
    p = np.exp(z - z.max())
    p /= p.sum()
    np.testing.assert_allclose(np.bincount(groups, weights=p), 0.25, atol=1e-5)


def _offset_quadratic_regret(name, per_context, seed, iterations=150):
    """A contextual quadratic plus a large context-only term ``-10 |c|^2``; candidates come in groups of
    ``per_context`` sharing a context. Returns the mean regret of ``M phi(c)`` over fresh contexts."""
    d, k = 4, 2
    rng = np.random.default_rng(0)
    gain, bias = rng.standard_normal((d, k)), rng.standard_normal(d)

    def f(th, c):
        return -np.sum((th - (c @ gain.T + bias)) ** 2, axis=1) - 10 * np.sum(c**2, axis=1)

    opt = search.make(name, d, context_dim=k, seed=seed)
    r = np.random.default_rng(seed)
    for _ in range(iterations):
        n = opt.population_size
        c = np.repeat(r.uniform(-1, 1, (-(-n // per_context), k)), per_context, axis=0)[:n]
        th = opt.ask(contexts=c)
        opt.tell(th, f(th, c), c)
    test_c = r.uniform(-1, 1, (500, k))
    return -np.mean(f(opt.mean_for(test_c), test_c) + 10 * np.sum(test_c**2, axis=1))


def test_per_context_values_remove_a_context_only_return_term():
    """Groups sharing a context let contextual REPS compare like with like: the linear baseline of fresh contexts
    cannot absorb ``-10 |c|^2``, a value per context can."""
    grouped = [_offset_quadratic_regret("contextual_reps", 4, seed) for seed in range(3)]
    fresh = [_offset_quadratic_regret("contextual_reps", 1, seed) for seed in range(3)]
    assert max(grouped) < 1e-2 < 0.2 < min(fresh)


@pytest.mark.parametrize("name", CONTEXTUAL)
@pytest.mark.parametrize("per_context", [8, 16])
def test_few_contexts_per_generation_do_not_blow_up_the_gain(name, per_context):
    """One or two contexts per generation (here 16 candidates) span no direction of the context space at the
    start: the gain must not be extrapolated from them (it was, to regrets of ~1e3, before the guards)."""
    for seed in range(4):
        assert _offset_quadratic_regret(name, per_context, seed) < 1e-2
