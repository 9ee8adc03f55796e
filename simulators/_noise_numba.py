"""The sensor exposure of `simulators.camera.expose_signal` as one compiled pass over the sites (numba).

Per site: the electrons are an exact Poisson draw of the mean (Hormann's transformed rejection with
squeeze, PTRS, from 10 electrons up, as numpy's own `Generator.poisson`; the multiplication method
below), plus Gaussian read noise; then gain, black level, rounding and clipping to a uint16. The draws
come from the numpy `Generator` passed in, so a seed gives the same mosaic every time; they are not the
numpy reference's draws (another order), but the same distribution (tested against the Poisson pmf).
It is faster because every site's first PTRS proposal and its quick acceptance (which takes about three
in four) are computed for a block of sites in a loop without branches, which the compiler vectorizes,
the costly part of PTRS's test only for the rest, and no float64 or int64 frame is allocated.
"""

import math

import numba
import numpy as np

__all__ = ["expose_numba"]

#: From this mean on the Poisson draw is PTRS (Hormann 1993, as numpy), below it the multiplication method.
_PTRS_FROM = 10.0
#: Sites per block: their uniforms, first proposals and quick acceptance are computed a block at a time.
_BLOCK = 1024


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _poisson_small(lam, rng):
    """An exact Poisson draw (float) of a mean 0 <= `lam` < `_PTRS_FROM` (the multiplication method)."""
    if lam == 0.0:
        return 0.0
    limit = math.exp(-lam)
    k, prod = 0.0, rng.random()
    while prod > limit:
        k += 1.0
        prod *= rng.random()
    return k


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _proposal(lam, a, b, u):
    """PTRS's proposal (float) for the uniform u - 1/2 = `u`; -inf at its pole u = -1/2."""
    return math.floor((2.0 * a / (0.5 - abs(u)) + b) * u + lam + 0.43)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _slow_accepts(lam, a, b, u, v, k):
    """PTRS's test of a proposal k from (u, v) that its quick acceptance did not take."""
    us = 0.5 - abs(u)
    if us == 0.0 or k < 0.0 or (us < 0.013 and v > us):
        return False
    # log(v) + log(invalpha) - log(a / us^2 + b) <= -lam + k log(lam) - log(k!), with one logarithm on the
    # left and Stirling's series for log(k!)
    invalpha = 1.1239 + 1.1328 / (b - 3.4)
    return math.log(v * invalpha / (a / (us * us) + b)) <= -lam + k * math.log(lam) - _log_factorial(k)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ptrs_rest(lam, a, b, vr, u, v, k, rng):
    """Finish PTRS for a mean `lam` >= `_PTRS_FROM` whose first proposal k from (u, v) the quick acceptance
    did not take: its full test, then fresh proposals from `rng` until one is accepted."""
    while not _slow_accepts(lam, a, b, u, v, k):
        u = rng.random() - 0.5
        v = rng.random()
        k = _proposal(lam, a, b, u)
        if 0.5 - abs(u) >= 0.07 and v <= vr:
            return k
    return k


#: log(k!) for k = 0..9, below where Stirling's series with `_STIRLING` is accurate to double precision.
_LOG_FACTORIALS = np.array([math.lgamma(k + 1.0) for k in range(10)])
#: Coefficients of Stirling's series of log Gamma in 1 / x^2 (numpy's `random_loggam`).
_STIRLING = np.array(
    [
        8.333333333333333e-02,
        -2.777777777777778e-03,
        7.936507936507937e-04,
        -5.952380952380952e-04,
        8.417508417508418e-04,
        -1.917526917526918e-03,
        6.410256410256410e-03,
        -2.955065359477124e-02,
        1.796443723688307e-01,
        -1.39243221690590e00,
    ]
)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _log_factorial(k):
    """log(k!) of a whole number k >= 0 (float): a table below 10, Stirling's series of log Gamma(k + 1) above."""
    if k < 10.0:
        return _LOG_FACTORIALS[int(k)]
    x = k + 1.0
    x2 = 1.0 / (x * x)
    series = _STIRLING[9]
    for i in range(8, -1, -1):
        series = series * x2 + _STIRLING[i]
    return series / x + _HALF_LOG_2PI + (x - 0.5) * math.log(x) - x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def expose_numba(signal, exposure_s, read_noise_e, gain, black, white, rng, out):
    """Expose `signal` float (H, W) electrons per second for `exposure_s` s into `out` uint16 (H, W).

    read_noise_e: standard deviation of the read noise (electrons); gain: digital numbers per electron;
    black, white: digital numbers of no light and the clipping level; rng: a numpy Generator. Returns the
    number of sites whose mean is negative, NaN or infinite (left undrawn; the caller refuses the signal).
    """
    invalid = 0
    sites, mosaic = signal.ravel(), out.ravel()
    lam, a, b, vr = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    u, v, k = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    taken = np.empty(_BLOCK, np.bool_)
    for start in range(0, sites.size, _BLOCK):
        n = min(_BLOCK, sites.size - start)
        for i in range(n):
            u[i] = rng.random() - 0.5
            v[i] = rng.random()
        # every site's first PTRS proposal and its quick acceptance, in a loop without draws or branches
        # (which the compiler vectorizes); about three in four are taken here
        for i in range(n):
            lam[i] = np.float64(sites[start + i]) * exposure_s
            b[i] = 0.931 + 2.53 * math.sqrt(lam[i])
            a[i] = -0.059 + 0.02483 * b[i]
            vr[i] = 0.9277 - 3.6224 / (b[i] - 2.0)
            k[i] = _proposal(lam[i], a[i], b[i], u[i])
            taken[i] = (0.5 - abs(u[i]) >= 0.07) & (v[i] <= vr[i]) & (lam[i] >= _PTRS_FROM)
        for i in range(n):
            if not (0.0 <= lam[i] < np.inf):
                invalid += 1
            elif lam[i] < _PTRS_FROM:
                k[i] = _poisson_small(lam[i], rng)  # its first uniforms are left unused
            elif not taken[i]:
                k[i] = _ptrs_rest(lam[i], a[i], b[i], vr[i], u[i], v[i], k[i], rng)
        for i in range(n):
            dn = np.rint(black + (k[i] + read_noise_e * rng.standard_normal()) * gain)
            mosaic[start + i] = min(max(dn, 0.0), white)
    return invalid
