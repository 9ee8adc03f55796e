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

__all__ = [
    "best_placement",
    "check_placement",
    "placement_scores",
    "placement_correlation",
    "search_window",
    "MAX_SEARCH_SIDE",
    "PLACEMENT_MIN_CORRELATION",
    "PLACEMENT_MARGIN",
]

#: The search runs on the photographs at most this many texels on a side (area-averaged above it).
MAX_SEARCH_SIDE = 768
#: The photographs must correlate at least this much with the sample somewhere near --sample-at, and no
#: other placement near it may beat --sample-at by more than the margin, or the run warns (`check_placement`;
#: chosen on wood and leather: right placements 0.995-0.999, shifted ones at most 0.10, another material's
#: photographs at most 0.12; the held-out families' right placements 0.965-1.000).
PLACEMENT_MIN_CORRELATION, PLACEMENT_MARGIN = 0.5, 0.2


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


def placement_scores(photos, valid, c_sample):
    """The sample's `c_sample` (h, w, m) correlation with the photographs `photos` (Y, X, m) (valid
    (Y, X, m) bool; a window of the grid) at every placement inside the window, per row weighted by the
    sample's variance in it: (the weighted sums (Y', X') over the rows, the weights' sum, the window's
    area-averaging factor), or None where the sample shows no texture (no row varies). Sums and weights of
    several sets of photographs on the same window add (`best_placement` divides)."""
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
        return None
    c = c - c.mean(axis=(0, 1))
    var_c = (c**2).mean(axis=(0, 1))  # (m,)
    if not np.any(var_c > 1e-12):
        return None
    n = sh * sw
    cov = np.stack([fftconvolve(p[..., r], c[::-1, ::-1, r], mode="valid") for r in range(m)], axis=2) / n
    mean_p = _box_sums(p, sh, sw) / n
    var_p = np.maximum(_box_sums(p**2, sh, sw) / n - mean_p**2, 0.0)
    rho = cov / np.sqrt(np.maximum(var_p * var_c, 1e-24))
    return (rho * var_c).sum(axis=2), float(var_c.sum()), f


def best_placement(scores, at):
    """From `placement_scores` (or their sums over sets of photographs; None: no texture): {"at": the
    correlation at `at` = (x, y) in the window, "best": the largest over every placement, "best_at": (x, y)
    of it in the window's texels, "factor": the area-averaging factor}; correlations in [-1, 1], None
    without texture."""
    if scores is None:
        return {"at": None, "best": None, "best_at": None, "factor": None}
    sums, weight, f = scores
    score = sums / weight
    ax, ay = at[0] // f, at[1] // f
    by, bx = np.unravel_index(np.argmax(score), score.shape)
    return {
        "at": float(score[min(ay, score.shape[0] - 1), min(ax, score.shape[1] - 1)]),
        "best": float(score[by, bx]),
        "best_at": (int(bx * f), int(by * f)),
        "factor": f,
    }


def placement_correlation(photos, valid, c_sample, at):
    """Agreement of the photographs `photos` (Y, X, m) (valid (Y, X, m) bool; a window of the output)
    with the sample's values `c_sample` (h, w, m) placed at `at` = (x, y) in the window: `best_placement`
    of their `placement_scores`."""
    return best_placement(placement_scores(photos, valid, c_sample), at)


def check_placement(found, sample_hw, sample_at, origin, what, advice):
    """Judge `found` (`best_placement` of the sample (h, w) = `sample_hw` at `sample_at` (x, y) of the grid,
    in a search window whose texel (0, 0) is the grid's `origin` (x, y)). Returns {"correlation", "best",
    "best_at" (grid texels), "warning"}: a warning (None where they agree) when no placement within the
    window reaches PLACEMENT_MIN_CORRELATION (then `advice` ends it), or one away from `sample_at` beats it
    by PLACEMENT_MARGIN. `what` names the photographs."""
    h, w = sample_hw
    x, y = sample_at
    out = {"correlation": found["at"], "best": found["best"], "best_at": None, "warning": None}
    if found["at"] is None:
        return out  # the sample shows no texture in the photographs' rows: nothing to compare
    best_at = (found["best_at"][0] + origin[0], found["best_at"][1] + origin[1])
    out["best_at"] = list(best_at)
    near = max(abs(best_at[0] - x), abs(best_at[1] - y)) <= found["factor"]
    if found["best"] < PLACEMENT_MIN_CORRELATION:
        out["warning"] = (
            f"the sample does not appear in {what} at --sample-at {x},{y} or near it (correlation "
            f"{found['at']:.2f}, at most {found['best']:.2f} within {w}x{h} texels of it): {advice}"
        )
    elif not near and found["best"] - found["at"] > PLACEMENT_MARGIN:
        out["warning"] = (
            f"the sample matches {what} at {best_at[0]},{best_at[1]} (correlation {found['best']:.2f}) much "
            f"better than at --sample-at {x},{y} ({found['at']:.2f}): is --sample-at right?"
        )
    return out
