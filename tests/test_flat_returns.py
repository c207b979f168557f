"""Issue 12, section 6: optimizers stay finite, with their step size inside documented bounds, when the returns say
nothing (constant), little (random, plateau) or span a hundred orders of magnitude (heavy-tailed); ``stop()`` names
what it sees; MORE's model is invariant to the scale of the returns; the covariance form follows the dimension.

(CMA-ES, TR-CMA-ES, xNES and SNES: tests/test_flat_returns_cmaes.py.)
"""

import time
import warnings

import numpy as np
import pytest

from sb3_policysearch import search
from sb3_policysearch.search.base import FULL_COVARIANCE_MAX_DIM, StepSizeControl
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.surrogate import FULL_MODEL_MAX_DIM

DIM, CONTEXT_DIM = 10, 2
OPTIMIZERS = ["cem", "pgpe", "reps", "rwr", "more", "pi2cma", "contextual_reps", "contextual_more"]
#: (evaluations, population) of the long runs: 1e5 evaluations where that keeps a run near 3 s on one shared core,
#: otherwise the largest count that does (REPS, MORE and the contextual ones spend ~10-30 ms per generation in their
#: dual / bound projections, whatever the population)
LONG_RUNS = {
    "cem": (100_000, 100),
    "pgpe": (100_000, 100),
    "rwr": (100_000, 100),
    "pi2cma": (100_000, 100),
    "reps": (6_000, 50),
    "more": (4_000, 40),
    "contextual_reps": (4_000, 40),
    "contextual_more": (6_000, 40),
}


def make(name, dim=DIM, **kwargs):
    if name.startswith("contextual"):
        kwargs["context_dim"] = CONTEXT_DIM
    return search.make(name, dim, sigma=1.0, seed=0, **kwargs)


def generation(opt, rng, returns_of):
    """One ask/tell; returns the candidates."""
    if opt.name.startswith("contextual"):
        contexts = rng.standard_normal((opt.population_size, CONTEXT_DIM))
        x = opt.ask(contexts=contexts)
        opt.tell(x, returns_of(x), contexts)
    else:
        x = opt.ask()
        opt.tell(x, returns_of(x))
    return x


def principal_stds(opt):
    """Standard deviations along the principal axes (singular values of the factor: accurate for every axis)."""
    factor = opt.dist.std if isinstance(opt.dist, DiagGaussian) else opt.dist.chol
    return np.abs(factor) if factor.ndim == 1 else np.linalg.svd(factor, compute_uv=False)


def returns_kind(kind, rng):
    def constant(x):
        return np.full(x.shape[0], 3.0)

    def random(x):
        return rng.standard_normal(x.shape[0])

    def heavy(x):  # magnitudes from 1e-10 to 1e100, both signs
        return rng.choice([-1.0, 1.0], x.shape[0]) * 10.0 ** rng.uniform(-10, 100, x.shape[0])

    def plateau(x):  # the floor of a sphere: mostly equal once the search sits on the top level
        return np.floor(-np.sum(x**2, axis=1) / DIM)

    return {"constant": constant, "random": random, "heavy": heavy, "plateau": plateau}[kind]


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_constant_returns_keep_the_distribution_and_report_flatfitness(name):
    """A generation of equal returns says nothing: 3e4 evaluations in 10-d leave the step size where it started
    (before: CEM and RWR collapsed to ~1e-6, REPS grew 770x along some axes and lost others, PI2-CMA shrank to 1e-8),
    and ``stop()`` says 'flatfitness'."""
    opt = make(name)
    rng = np.random.default_rng(1)
    start_mean, start_cov = (opt.gain if hasattr(opt, "gain") else opt.mean), opt.cov
    assert opt.stop() == []
    evaluations, lo, hi = 0, 1.0, 1.0
    while evaluations < 30_000:
        x = generation(opt, rng, returns_kind("constant", rng))
        evaluations += x.shape[0]
        stds = principal_stds(opt)
        lo, hi = min(lo, stds.min()), max(hi, stds.max())
    assert 1e-3 <= lo and hi <= 1e3
    np.testing.assert_array_equal(opt.cov, start_cov)  # kept, not moved as a random walk
    np.testing.assert_array_equal(opt.gain if hasattr(opt, "gain") else opt.mean, start_mean)
    assert "flatfitness" in opt.stop()
    assert opt.flat_generations >= StepSizeControl.tol_flat_fitness
    # one informative generation ends the flat streak
    generation(opt, rng, returns_kind("random", rng))
    assert "flatfitness" not in opt.stop()


@pytest.mark.parametrize("kind", ["random", "heavy", "plateau"])
@pytest.mark.parametrize("name", OPTIMIZERS)
def test_uninformative_returns_stay_finite_and_inside_the_bounds(name, kind):
    """Random, heavy-tailed and plateau returns: every candidate finite, every principal standard deviation inside
    ``[min_std_ratio, max_std_ratio] * sigma0`` and the condition number at most ``max_condition`` after every
    generation (before: MORE's std reached 1e66 under random returns and non-finite values under heavy-tailed ones,
    REPS's covariance became singular, PI2-CMA's std fell to 1e-16)."""
    evaluations_wanted, population = LONG_RUNS[name]
    opt = make(name, population_size=population)
    rng = np.random.default_rng(2)
    returns_of = returns_kind(kind, rng)
    lo, hi = opt.min_std_ratio * opt.initial_std, opt.max_std_ratio * opt.initial_std
    evaluations, start = 0, time.perf_counter()
    while evaluations < evaluations_wanted:
        x = generation(opt, rng, returns_of)
        evaluations += x.shape[0]
        assert np.all(np.isfinite(x))
        stds = principal_stds(opt)
        assert stds.min() >= lo * (1 - 1e-6) and stds.max() <= hi * (1 + 1e-6)
        assert stds.max() / stds.min() <= np.sqrt(opt.max_condition) * (1 + 1e-4)
    assert "nonfinite" not in opt.stop()
    assert time.perf_counter() - start < 30  # a few seconds; a guard against a slow path, not a benchmark


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_stop_names_tolupsigma_and_tolx(name):
    """``stop()`` reports a distribution that widened 1e4-fold over its start ('tolupsigma', pycma's creeping
    criterion) or shrank below ``tol_x`` ('tolx'); empty in between."""
    opt = make(name)
    assert opt.stop() == []
    for factor, reason in [(2e4, "tolupsigma"), (1e-12, "tolx")]:
        if name.startswith("contextual"):
            opt.dist.chol = factor * np.eye(DIM)
        elif isinstance(opt.dist, DiagGaussian):
            opt.dist = DiagGaussian(opt.dist.mean, np.full(DIM, factor))
        else:
            opt.dist = Gaussian(opt.dist.mean, chol=factor * np.eye(DIM))
        assert reason in opt.stop()


def test_cem_ties_at_the_elite_boundary_share_their_places():
    """Plateau returns: which of the tied candidates become elites must not depend on their order."""
    opt = search.make("cem", 2, population_size=8, elite_fraction=0.25)
    w = opt.sample_weights(np.array([1.0, 1.0, 1.0, 5.0, 1.0, 1.0, 1.0, 1.0]))
    np.testing.assert_allclose(w, [1 / 14] * 3 + [0.5] + [1 / 14] * 4)


@pytest.mark.parametrize("name", ["more", "contextual_more"])
def test_more_update_is_invariant_to_the_scale_and_shift_of_the_returns(name):
    """Returns ``r`` and ``1e6 r + 3`` give the same updates, with ``r`` spanning 1e-10 to 1e160 in magnitude, and
    the updates learn from them (before: ``np.std`` of such returns overflowed to inf, every standardised return
    became 0 for the one run and not the other: the two runs parted)."""
    a, b = make(name, dim=4), make(name, dim=4)
    start = a.gain if name == "contextual_more" else a.mean
    rng = np.random.default_rng(3)
    for _ in range(6):
        if name == "contextual_more":
            contexts = rng.standard_normal((a.population_size, CONTEXT_DIM))
            x = a.ask(contexts=contexts)
            np.testing.assert_allclose(b.ask(contexts=contexts), x, rtol=1e-5, atol=1e-7)
        else:
            contexts = None
            x = a.ask()
            np.testing.assert_allclose(b.ask(), x, rtol=1e-5, atol=1e-7)
        r = rng.choice([-1.0, 1.0], x.shape[0]) * 10.0 ** rng.uniform(-10, 160, x.shape[0])
        a.tell(x, r, contexts) if contexts is not None else a.tell(x, r)
        b.tell(x, 1e6 * r + 3.0, contexts) if contexts is not None else b.tell(x, 1e6 * r + 3.0)
        np.testing.assert_allclose(b.cov, a.cov, rtol=1e-5, atol=1e-12)
    assert np.all(np.isfinite(a.cov))
    assert np.linalg.norm((a.gain if name == "contextual_more" else a.mean) - start) > 0.1


@pytest.mark.parametrize("name", ["cem", "reps", "rwr", "more", "pi2cma"])
def test_covariance_form_follows_the_dimension(name):
    """``diagonal=None`` (the default) is full up to FULL_COVARIANCE_MAX_DIM and diagonal above, with a notice; the
    resolved form is what ``state_dict`` saves (before: full in every dimension, 25-42 s per tell at 4.5k)."""
    assert not make(name).diagonal and isinstance(make(name).dist, Gaussian)
    with pytest.warns(UserWarning, match="diagonal"):
        opt = make(name, dim=FULL_COVARIANCE_MAX_DIM + 1)
    assert opt.diagonal and isinstance(opt.dist, DiagGaussian)
    assert opt.state_dict()["diagonal"] is True
    x = opt.ask()
    opt.tell(x, -np.sum(x**2, axis=1))
    assert isinstance(opt.dist, DiagGaussian)
    assert make(name, diagonal=True).diagonal


def test_more_quadratic_model_follows_the_dimension():
    """A full quadratic has 1 + d + d(d+1)/2 coefficients: above FULL_MODEL_MAX_DIM MORE fits a diagonal one (with
    a notice), a full model on a diagonal distribution is refused with the fix, and the diagonal MORE still
    learns."""
    assert make("more").model == "full"
    with pytest.warns(UserWarning, match="diagonal quadratic model"):
        opt = make("more", dim=FULL_MODEL_MAX_DIM + 1)
    assert opt.model == "diagonal" and not opt.diagonal
    with pytest.raises(ValueError, match="diagonal=False"):
        make("more", diagonal=True, model="full")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opt = make("more", diagonal=True)
    assert opt.model == "diagonal"
    f = lambda x: -np.sum((x - 1.0) ** 2, axis=1)  # noqa: E731
    start = np.linalg.norm(opt.mean - 1.0)
    for _ in range(60):
        x = opt.ask()
        opt.tell(x, f(x))
    assert np.linalg.norm(opt.mean - 1.0) < 0.05 * start


def test_episodic_mlp_policy_gets_a_diagonal_covariance_by_default():
    """A 64x64 MlpPolicy on Pendulum has ~4.5k actor parameters: CEM's default is then diagonal (before: full, 25-42 s
    per generation), and the saved state keeps the resolved form."""
    from sb3_policysearch import CEM

    with pytest.warns(UserWarning, match="diagonal covariance"):
        model = CEM("MlpPolicy", "Pendulum-v1", n_envs=1, seed=0)
    assert model.search.dim > FULL_COVARIANCE_MAX_DIM
    assert isinstance(model.search.dist, DiagGaussian)
    assert model.search.state_dict()["diagonal"] is True
