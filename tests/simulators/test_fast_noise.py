"""The compiled sensor exposure (`simulators._noise_numba`) against the exact Poisson distribution and the
numpy reference of `simulators.camera.expose_signal`."""

import numpy as np
import pytest
from scipy import stats

from btfcore.errors import DataError, InputError
from simulators.camera import EXPOSE_METHODS, SensorModel, expose_signal

#: A chi-square test of the draws against the Poisson pmf must not reject them at this level (seeded, so
#: the same draws every run).
PMF_P_MIN = 1e-3
#: Fewest expected draws per chi-square bin (the tails are merged into the end bins).
MIN_EXPECTED = 20
#: Sample moments must lie this many standard errors from the Poisson's (mean, variance, third moment).
MOMENT_Z = 5.0
#: The means tested: 0, the multiplication method's range, both sides of the switch to PTRS at 10, PTRS.
MEANS = (0.0, 0.4, 3.0, 9.99, 10.0, 27.5, 1000.0, 18000.0)


def _counting_sensor():
    """A sensor whose mosaic is the electron count itself: gain 1, no black level, no read noise."""
    return SensorModel(full_well_e=65535.0, read_noise_e=0.0, bits=16, black_level=0, white_level=65535, vignetting=0)


def _draws(mean, shape, method, seed):
    signal = np.full(shape, mean, np.float32)  # electrons per second, exposed for 1 s
    return expose_signal(signal, 1.0, _counting_sensor(), np.random.default_rng(seed), method=method).ravel()


def _binned(draws, lam):
    """Observed and expected counts (n,) of draws of Poisson(lam) in bins of at least MIN_EXPECTED expected."""
    lo, hi = int(stats.poisson.ppf(1e-9, lam)), int(stats.poisson.isf(1e-9, lam))
    expected = stats.poisson.pmf(np.arange(lo, hi + 1), lam) * draws.size
    expected[0] += stats.poisson.cdf(lo - 1, lam) * draws.size
    expected[-1] += stats.poisson.sf(hi, lam) * draws.size
    observed = np.bincount(np.clip(draws.astype(np.int64), lo, hi) - lo, minlength=hi - lo + 1)
    bins_o, bins_e, o, e = [], [], 0, 0.0
    for oi, ei in zip(observed, expected):
        o, e = o + oi, e + ei
        if e >= MIN_EXPECTED:
            bins_o.append(o)
            bins_e.append(e)
            o, e = 0, 0.0
    bins_o[-1] += o
    bins_e[-1] += e
    return np.array(bins_o), np.array(bins_e)


@pytest.mark.parametrize("method", EXPOSE_METHODS)
@pytest.mark.parametrize("mean", MEANS)
def test_electron_counts_follow_the_poisson_pmf(method, mean):
    lam = float(np.float32(mean))
    draws = _draws(mean, (400, 500), method, seed=int(10 * mean) + 1)
    if lam == 0.0:
        assert np.all(draws == 0)
        return
    observed, expected = _binned(draws, lam)
    assert stats.chisquare(observed, expected).pvalue > PMF_P_MIN


@pytest.mark.parametrize("mean", (30.0, 1000.0, 5000.0))
def test_compiled_counts_have_the_poisson_moments(mean):
    """Mean, variance and third central moment all equal the mean: a normal approximation's skew of 0 fails."""
    lam = float(np.float32(mean))
    x = _draws(mean, (1200, 1600), "numba", seed=7).astype(np.float64)
    n = x.size
    d = x - lam
    assert abs(d.mean()) < MOMENT_Z * np.sqrt(lam / n)
    assert abs((d**2).mean() - lam) < MOMENT_Z * np.sqrt((2 * lam**2 + lam) / n)
    assert abs((d**3).mean() - lam) < MOMENT_Z * np.sqrt((15 * lam**3 + 25 * lam**2 + lam) / n)


def test_compiled_exposure_matches_the_reference_level_by_level():
    """The default sensor (read noise, gain, black level, clipping): per signal level the mosaics of both
    methods have the same mean and variance within their standard errors below the full well, and clip as
    often at and above it."""
    sensor = SensorModel()
    unclipped = (0.0, 50.0, 900.0, 4000.0, 19000.0)  # electrons
    levels = np.array(unclipped + (20100.0, 40000.0))
    signal = np.repeat(levels, 40000).reshape(len(levels) * 100, 400).astype(np.float32) / np.float32(0.01)
    mosaics = {m: expose_signal(signal, 0.01, sensor, np.random.default_rng(3), method=m) for m in EXPOSE_METHODS}
    for m in mosaics.values():
        assert m.dtype == np.uint16 and m.shape == signal.shape
    a, b = (mosaics[m].reshape(len(levels), -1).astype(np.float64) for m in ("numba", "numpy"))
    n = a.shape[1]
    for i in range(len(unclipped)):
        var = max(a[i].var(), b[i].var())
        assert abs(a[i].mean() - b[i].mean()) <= MOMENT_Z * np.sqrt(2 * var / n)
        assert abs(a[i].var() - b[i].var()) <= MOMENT_Z * var * np.sqrt(4 / n)
    for i in range(len(unclipped), len(levels)):
        pa, pb = (a[i] == sensor.white_level).mean(), (b[i] == sensor.white_level).mean()
        assert abs(pa - pb) <= MOMENT_Z * np.sqrt(2 * max(pa * (1 - pa), 1 / n) / n)
    assert np.all(a[-1] == sensor.white_level) and np.all(b[-1] == sensor.white_level)


def test_compiled_exposure_repeats_for_a_seed_and_differs_between_seeds(rng):
    signal = rng.uniform(0, 3e5, (60, 80)).astype(np.float32)
    sensor = SensorModel()
    first, again, other = (expose_signal(signal, 0.02, sensor, np.random.default_rng(s)) for s in (5, 5, 6))
    assert np.array_equal(first, again) and not np.array_equal(first, other)
    as_float64 = expose_signal(signal.astype(np.float64), 0.02, sensor, np.random.default_rng(5))
    assert np.array_equal(first, as_float64)


def test_unknown_exposure_method_is_refused():
    with pytest.raises(InputError, match="choose one of numba, numpy"):
        expose_signal(np.zeros((4, 4), np.float32), 0.01, SensorModel(), np.random.default_rng(0), method="gpu")


@pytest.mark.parametrize("method", EXPOSE_METHODS)
@pytest.mark.parametrize("bad", (-1.0, np.nan, np.inf))
def test_a_negative_or_non_finite_signal_is_refused(method, bad):
    signal = np.full((4, 6), 1e5, np.float32)
    signal[2, 3] = bad
    with pytest.raises(DataError, match="negative, NaN or infinite"):
        expose_signal(signal, 0.01, SensorModel(), np.random.default_rng(0), method=method)
