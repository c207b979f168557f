"""Gaussian maths against closed forms, dense linear algebra and scipy."""

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_policysearch.search import ContextualGaussian, DiagGaussian, Gaussian
from sb3_policysearch.search.linalg import cholesky


def random_spd(rng, d, cond=10.0):
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    eig = np.exp(rng.uniform(0, np.log(cond), d))
    return q @ np.diag(eig) @ q.T


def dense_kl(m0, s0, m1, s1):
    """KL(N0 || N1) with inv and slogdet: the textbook formula."""
    d = m0.shape[0]
    s1_inv = np.linalg.inv(s1)
    diff = m1 - m0
    return 0.5 * (
        np.trace(s1_inv @ s0) + diff @ s1_inv @ diff - d + np.linalg.slogdet(s1)[1] - np.linalg.slogdet(s0)[1]
    )


@settings(max_examples=30, deadline=None)
@given(d=st.integers(1, 8), seed=st.integers(0, 10_000))
def test_log_prob_and_entropy_match_scipy(d, seed):
    rng = np.random.default_rng(seed)
    mean, cov = rng.standard_normal(d), random_spd(rng, d)
    g = Gaussian(mean, cov=cov)
    x = rng.standard_normal((5, d)) * 2
    ref = scipy.stats.multivariate_normal(mean, cov)
    np.testing.assert_allclose(g.log_prob(x), ref.logpdf(x).reshape(-1), rtol=1e-9, atol=1e-9)
    assert g.entropy() == pytest.approx(ref.entropy(), rel=1e-10, abs=1e-10)
    std = np.exp(rng.standard_normal(d))
    dg = DiagGaussian(mean, std)
    ref_d = scipy.stats.multivariate_normal(mean, np.diag(std**2))
    np.testing.assert_allclose(dg.log_prob(x), ref_d.logpdf(x).reshape(-1), rtol=1e-9, atol=1e-9)
    assert dg.entropy() == pytest.approx(ref_d.entropy(), rel=1e-10, abs=1e-10)


@settings(max_examples=30, deadline=None)
@given(d=st.integers(1, 8), seed=st.integers(0, 10_000))
def test_kl_matches_dense_formula(d, seed):
    rng = np.random.default_rng(seed)
    p = Gaussian(rng.standard_normal(d), cov=random_spd(rng, d))
    q = Gaussian(rng.standard_normal(d), cov=random_spd(rng, d))
    assert p.kl(q) == pytest.approx(dense_kl(p.mean, p.cov, q.mean, q.cov), rel=1e-8, abs=1e-10)
    assert p.kl(p) == pytest.approx(0.0, abs=1e-10)
    # diagonal and mixed
    dp = DiagGaussian(rng.standard_normal(d), np.exp(rng.standard_normal(d)))
    assert dp.kl(q) == pytest.approx(dense_kl(dp.mean, dp.cov, q.mean, q.cov), rel=1e-8, abs=1e-10)
    assert q.kl(dp) == pytest.approx(dense_kl(q.mean, q.cov, dp.mean, dp.cov), rel=1e-8, abs=1e-10)


def test_kl_matches_monte_carlo():
    rng = np.random.default_rng(0)
    p = Gaussian(np.array([0.3, -0.2, 1.0]), cov=random_spd(rng, 3, cond=4))
    q = Gaussian(np.zeros(3), cov=random_spd(rng, 3, cond=4))
    x = p.sample(400_000, rng)
    mc = np.mean(p.log_prob(x) - q.log_prob(x))
    assert p.kl(q) == pytest.approx(mc, abs=0.01)


def test_sampling_moments():
    rng = np.random.default_rng(1)
    cov = random_spd(rng, 4)
    g = Gaussian(np.arange(4.0), cov=cov)
    x = g.sample(200_000, rng)
    np.testing.assert_allclose(x.mean(0), g.mean, atol=0.03)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.05 * np.abs(cov).max())


@settings(max_examples=20, deadline=None)
@given(d=st.integers(1, 6), seed=st.integers(0, 10_000))
def test_natural_parameters_round_trip(d, seed):
    rng = np.random.default_rng(seed)
    g = Gaussian(rng.standard_normal(d), cov=random_spd(rng, d))
    lin, prec = g.natural_params()
    np.testing.assert_allclose(prec, np.linalg.inv(g.cov), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(lin, np.linalg.solve(g.cov, g.mean), rtol=1e-8, atol=1e-10)
    back = Gaussian.from_natural(lin, prec)
    np.testing.assert_allclose(back.mean, g.mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(back.cov, g.cov, rtol=1e-8, atol=1e-10)
    dg = DiagGaussian(g.mean, np.exp(rng.standard_normal(d)))
    back_d = DiagGaussian.from_natural(*dg.natural_params())
    np.testing.assert_allclose(back_d.mean, dg.mean, rtol=1e-10)
    np.testing.assert_allclose(back_d.std, dg.std, rtol=1e-10)


def test_weighted_fit_is_maximum_likelihood():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((50, 3))
    w = rng.uniform(size=50)
    g = Gaussian.fit(x, w)
    wn = w / w.sum()
    mean = wn @ x
    np.testing.assert_allclose(g.mean, mean)
    np.testing.assert_allclose(g.cov, ((x - mean) * wn[:, None]).T @ (x - mean), atol=1e-12)
    # perturbing the fit lowers the weighted log-likelihood
    ll = wn @ g.log_prob(x)
    for _ in range(10):
        other = Gaussian(g.mean + 0.05 * rng.standard_normal(3), cov=g.cov * rng.uniform(0.9, 1.1))
        assert wn @ other.log_prob(x) < ll
    dg = DiagGaussian.fit(x, w)
    np.testing.assert_allclose(dg.std**2, np.diag(g.cov), rtol=1e-10)


def test_contextual_gaussian():
    rng = np.random.default_rng(3)
    gain = rng.standard_normal((2, 3))  # phi(c) = [1, c1, c2]
    cov = random_spd(rng, 2)
    cg = ContextualGaussian(gain, chol=np.linalg.cholesky(cov))
    ctx = rng.standard_normal((6, 2))
    means = cg.mean(ctx)
    np.testing.assert_allclose(means, gain[:, 0] + ctx @ gain[:, 1:].T)
    thetas = cg.sample(ctx, rng)
    ref = [scipy.stats.multivariate_normal(m, cov).logpdf(t) for m, t in zip(means, thetas, strict=True)]
    np.testing.assert_allclose(cg.log_prob(thetas, ctx), ref, rtol=1e-9)
    other = ContextualGaussian(gain + 0.1, chol=np.linalg.cholesky(cov) * 1.2)
    expected = np.mean([dense_kl(m0, cov, m1, other.cov) for m0, m1 in zip(means, other.mean(ctx), strict=True)])
    assert cg.expected_kl(other, ctx) == pytest.approx(expected, rel=1e-8)
    assert cg.entropy() == pytest.approx(cg.condition(ctx[0]).entropy())
    with pytest.raises(ValueError, match="feature map"):
        ContextualGaussian(np.zeros((2, 5))).mean(ctx)


def test_cholesky_repairs_semidefinite_and_rejects_indefinite():
    v = np.array([[1.0, 2.0]])
    psd = v.T @ v  # rank one
    chol = cholesky(psd)
    np.testing.assert_allclose(chol @ chol.T, psd, atol=1e-6)
    with pytest.raises(ValueError, match="not positive definite"):
        cholesky(np.diag([1.0, -1.0]))
    with pytest.raises(ValueError, match="NaN"):
        cholesky(np.array([[np.nan]]))
