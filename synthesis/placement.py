"""Does the sample lie where `--sample-at` says, in the photographs?

The enlargement pins the measured sample at `sample_at` and takes the photographs there as showing it. A
wrong position, or photographs of another material, give a result that looks plausible and is wrong
(the blend noise estimated from the sample's residuals grows, nothing fails). This module measures the
agreement: per constraint row the correlation over the sample's texels between the log photographs and
the sample's own log constraint values, at `sample_at` and at every other placement in the sample's
neighbourhood (FFT cross-correlation, box sums for the photographs' local means and variances),
averaged over the rows weighted by the sample's variance in each row (rows where the sample shows
texture count more). Shapes: (H, W, m) photographs, (h, w, m) sample values, log radiance.
"""

import numpy as np
from scipy.signal import fftconvolve

__all__ = ["placement_correlation", "search_window", "MAX_SEARCH_SIDE"]

#: The search runs on the photographs at most this many texels on a side (area-averaged above it).
MAX_SEARCH_SIDE = 768


def search_window(size, sample_hw, sample_at):
    """(row slice, column slice) of the output within one sample size of the sample on every side."""
    (H, W), (h, w), (x, y) = size, sample_hw, sample_at
    return slice(max(0, y - h), min(H, y + 2 * h)), slice(max(0, x - w), min(W, x + 2 * w))


def _box_sums(a, h, w):
    """Sums of `a` (Y, X, m) over every h x w box inside it: (Y - h + 1, X - w + 1, m)."""
    c = np.zeros((a.shape[0] + 1, a.shape[1] + 1, a.shape[2]))
    c[1:, 1:] = np.cumsum(np.cumsum(a, axis=0), axis=1)
    return c[h:, w:] - c[:-h, w:] - c[h:, :-w] + c[:-h, :-w]


def _area_average(a, f):
    Y, X = (a.shape[0] // f) * f, (a.shape[1] // f) * f
    return a[:Y, :X].reshape(Y // f, f, X // f, f, -1).mean(axis=(1, 3))


def placement_correlation(photos, valid, c_sample, at):
    """Agreement of the photographs `photos` (Y, X, m) (valid (Y, X, m) bool; a window of the output)
    with the sample's values `c_sample` (h, w, m) placed at `at` = (x, y) in the window.

    Returns {"at": the correlation at `at`, "best": the largest over every placement of the sample inside
    the window, "best_at": (x, y) of it in the window's texels, "factor": the window's area-averaging
    factor}; correlations in [-1, 1], None where the sample shows no texture (no row varies)."""
    h, w, m = c_sample.shape
    f = max(1, -(-max(photos.shape[:2]) // MAX_SEARCH_SIDE))
    p = np.asarray(photos, np.float64)
    valid = np.asarray(valid, bool)
    row_mean = np.array([p[..., r][valid[..., r]].mean() if valid[..., r].any() else 0.0 for r in range(m)])
    p = np.where(valid, p, row_mean)  # an invalid texel: the row's mean, no covariance
    c = np.asarray(c_sample, np.float64)
    if f > 1:
        p, c = _area_average(p, f), _area_average(c, f)
    sh, sw = c.shape[:2]
    if sh < 2 or sw < 2 or p.shape[0] < sh or p.shape[1] < sw:
        return {"at": None, "best": None, "best_at": None, "factor": f}
    c = c - c.mean(axis=(0, 1))
    var_c = (c**2).mean(axis=(0, 1))  # (m,)
    if not np.any(var_c > 1e-12):
        return {"at": None, "best": None, "best_at": None, "factor": f}
    n = sh * sw
    cov = np.stack([fftconvolve(p[..., r], c[::-1, ::-1, r], mode="valid") for r in range(m)], axis=2) / n
    mean_p = _box_sums(p, sh, sw) / n
    var_p = np.maximum(_box_sums(p**2, sh, sw) / n - mean_p**2, 0.0)
    rho = cov / np.sqrt(np.maximum(var_p * var_c, 1e-24))
    score = (rho * var_c).sum(axis=2) / var_c.sum()  # (placements y, placements x)
    ax, ay = at[0] // f, at[1] // f
    by, bx = np.unravel_index(np.argmax(score), score.shape)
    return {
        "at": float(score[min(ay, score.shape[0] - 1), min(ax, score.shape[1] - 1)]),
        "best": float(score[by, bx]),
        "best_at": (int(bx * f), int(by * f)),
        "factor": f,
    }
