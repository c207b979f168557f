"""CMA-ES, TR-CMA-ES, xNES and SNES when the returns say nothing (issue 12, section 6): constant, purely random,
heavy-tailed and plateau returns keep the distribution finite and inside the documented bounds, ties carry no
information, populations of 2 and 3 work, and the covariance form scales with the dimension by default.

Evaluation counts are below the issue's 1e5 to keep each test at a few seconds: 3e4 for constant returns (as the
issue asks), 4e4 for random and heavy-tailed ones (past the points where the unbounded updates broke: xNES at
~1.7e4, CMA-ES at ~4e4), 2e4 on the staircase (CMA-ES overflowed at ~1.9e4).
``benchmarks/generation_time.py`` is the cost side; 1e5 evaluations were checked by hand (see the report).
"""

import warnings

import numpy as np
import pytest

from sb3_policysearch import CMAES, search
from sb3_policysearch.search.base import FULL_COVARIANCE_MAX_DIM, StepSizeControl
from sb3_policysearch.search.gaussian import DiagGaussian

NAMES = ["cmaes", "trcmaes", "xnes", "snes"]
D = 10
#: the axes are measured from eigvalsh(cov): at condition 1e14 its smallest eigenvalue is only known to ~1e-2
#: relative (eps * condition), so the bounds are checked with this slack
SLACK = 1.05


def _axis_stds(opt) -> np.ndarray:
    """Standard deviations of the search distribution along its principal axes."""
    if isinstance(opt.dist, DiagGaussian):
        return np.asarray(opt.dist.std)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(opt.cov), 0.0))


def _run(name, returns_of, evals, seed=0, **kwargs):
    """Run ``evals`` evaluations; return the optimizer and the smallest / largest axis standard deviation and the
    largest condition number seen after any generation."""
    opt = search.make(name, D, sigma=1.0, seed=seed, **kwargs)
    rng = np.random.default_rng(seed + 100)
    lo, hi, cond, n = np.inf, 0.0, 1.0, 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no overflow on the way
        while n < evals:
            x = opt.ask()
            opt.tell(x, returns_of(x, rng))
            n += len(x)
            s = _axis_stds(opt)
            assert np.all(np.isfinite(s)) and np.all(np.isfinite(opt.mean))
            lo, hi, cond = min(lo, s.min()), max(hi, s.max()), max(cond, (s.max() / s.min()) ** 2)
    return opt, lo, hi, cond


def _constant(x, rng):
    return np.full(len(x), 3.0)


def _random(x, rng):
    return rng.standard_normal(len(x))


def _heavy_tailed(x, rng):
    """Magnitudes from 1e-10 to 1e100, both signs, independent of the candidates."""
    return rng.choice([-1.0, 1.0], len(x)) * 10.0 ** rng.uniform(-10, 100, len(x))


def _staircase(x, rng):
    """A plateau objective: flat unit steps along the first coordinate (ties within a step, a ranking across)."""
    return np.floor(x[:, 0])


@pytest.mark.parametrize("name", NAMES)
def test_constant_returns_keep_the_step_size(name):
    """Before: xNES diverged to NaN (ValueError at ~2e4 evaluations), SNES's std grew to 5e3, CMA-ES's shrank to
    5e-4 (with sigma creeping up to overflow later) and TR-CMA-ES's to 3e-9. A generation of equal returns says
    nothing: the distribution stays where it is and stop() names flatfitness."""
    opt, lo, hi, _ = _run(name, _constant, 30_000)
    assert 1e-3 <= lo and hi <= 1e3, (lo, hi)
    assert "flatfitness" in opt.stop()


@pytest.mark.parametrize("name", NAMES)
def test_a_flat_generation_changes_nothing(name):
    opt = search.make(name, D, sigma=0.7, seed=1)
    x = opt.ask()
    opt.tell(x, -np.sum(x**2, axis=1))  # one informative generation first: paths are non-zero
    mean, cov = opt.mean, opt.cov
    x = opt.ask()
    stats = opt.tell(x, np.full(len(x), -2.5))
    np.testing.assert_array_equal(opt.mean, mean)
    np.testing.assert_array_equal(opt.cov, cov)
    assert stats["flat"] == 1.0


@pytest.mark.parametrize("returns_of", [_random, _heavy_tailed], ids=["random", "heavy_tailed"])
@pytest.mark.parametrize("name", NAMES)
def test_returns_independent_of_the_candidates_stay_inside_the_bounds(name, returns_of):
    """Purely random selection drives the shape of a full covariance into a random walk whose condition grows
    without bound: before, xNES broke with NaN at ~1.7e4 evaluations and CMA-ES's condition passed 1e14 before
    sigma overflowed at ~4e4. Now every axis stays within [min_std_ratio, max_std_ratio] * sigma0 and the
    condition at most max_condition (StepSizeControl, pycma's tolconditioncov)."""
    _, lo, hi, cond = _run(name, returns_of, 40_000)
    assert StepSizeControl.min_std_ratio / SLACK <= lo and hi <= StepSizeControl.max_std_ratio * SLACK
    assert cond <= StepSizeControl.max_condition * SLACK


@pytest.mark.parametrize("name", NAMES)
def test_a_plateau_objective_stays_inside_the_bounds(name):
    """On the staircase the search legitimately widens (it is a linear function in disguise): before, CMA-ES's
    sigma overflowed (OverflowError at ~1.9e4 evaluations); now it stops growing at max_std_ratio * sigma0 and
    stop() says tolupsigma, so a caller that runs past stop() gets finite candidates."""
    opt, _, hi, cond = _run(name, _staircase, 20_000)
    assert hi <= StepSizeControl.max_std_ratio * SLACK and cond <= StepSizeControl.max_condition * SLACK
    assert np.all(np.isfinite(opt.ask()))
    if hi > StepSizeControl.tol_up_sigma:
        assert "tolupsigma" in opt.stop()


@pytest.mark.parametrize("name", NAMES)
def test_ties_carry_no_information(name):
    """Reordering candidates of equal return must not change the update (ties get equal weights / utilities);
    before, the sampling order among them acted as a strict ranking."""
    results = []
    for flip in (False, True):
        opt = search.make(name, D, sigma=0.8, seed=3)
        x = opt.ask()
        r = np.repeat(np.arange(len(x) // 2, dtype=float), 2)[: len(x)]  # pairs of equal returns
        if len(r) < len(x):
            r = np.append(r, -1.0)
        if flip:  # swap the two members of every tied pair
            perm = np.arange(len(x))
            perm[: 2 * (len(x) // 2)] = perm[: 2 * (len(x) // 2)].reshape(-1, 2)[:, ::-1].ravel()
            x, r = x[perm], r[perm]
        opt.tell(x, r)
        results.append((opt.mean, opt.cov))
    np.testing.assert_allclose(results[0][0], results[1][0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(results[0][1], results[1][1], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("population", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_populations_of_two_and_three_work(name, population):
    """Before, CMA-ES and TR-CMA-ES raised ZeroDivisionError at construction (c_mu = 0 when mu_eff = 1, in the
    bounds of the negative weights). Measured on the 10-d sphere from f = 10, 6000 evaluations, seeds 0 and 1:
    CMA-ES 1e-10 / 1e-23 (lambda 2 / 3), SNES 3e-4 / 4e-24, TR-CMA-ES 0.66 / 8e-5, xNES 6.9 / 1e-2: with two
    candidates the utilities +-1/2 give xNES no step-size signal on a linear slope, so it barely moves (documented
    in docs/algorithms/xnes.md); TR-CMA-ES's bounded steps are slow there."""
    opt = search.make(name, D, mean=np.ones(D), sigma=0.5, seed=0, population_size=population)
    for _ in range(6000 // population):
        x = opt.ask()
        assert x.shape == (population, D)
        opt.tell(x, -np.sum(x**2, axis=1))
    target = {("trcmaes", 2): 1.0, ("xnes", 2): 8.0, ("xnes", 3): 0.05}.get((name, population), 1e-2)
    assert float(np.sum(opt.mean**2)) < target


@pytest.mark.parametrize("name", ["cmaes", "trcmaes", "xnes"])
def test_the_covariance_form_follows_the_dimension(name):
    """Full below FULL_COVARIANCE_MAX_DIM, diagonal above it with a notice (before: full at any size, 25-42 s per
    tell for a 4.5k-parameter MLP); an explicit choice is kept."""
    small = search.make(name, FULL_COVARIANCE_MAX_DIM)
    assert not isinstance(small.dist, DiagGaussian)
    with pytest.warns(UserWarning, match="diagonal"):
        large = search.make(name, FULL_COVARIANCE_MAX_DIM + 1)
    assert isinstance(large.dist, DiagGaussian)
    x = large.ask()
    large.tell(x, -np.sum(x**2, axis=1))
    assert isinstance(large.dist, DiagGaussian)
    key = "diagonal" if name == "xnes" else "separable"
    assert isinstance(search.make(name, 50, **{key: True}).dist, DiagGaussian)


def test_cmaes_on_an_mlp_policy_is_separable_and_saves_it(tmp_path):
    with pytest.warns(UserWarning, match="diagonal"):
        model = CMAES("MlpPolicy", "Pendulum-v1", seed=0)
    assert model.search.dim > FULL_COVARIANCE_MAX_DIM and model.search.separable
    assert model.search.c_diag.shape == (model.search.dim,)
    model.save(tmp_path / "cmaes")
    loaded = CMAES.load(tmp_path / "cmaes")
    assert loaded.search.separable and loaded.search.c_diag.shape == (loaded.search.dim,)
    np.testing.assert_array_equal(loaded.search.c_diag, model.search.c_diag)
