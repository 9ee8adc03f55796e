"""The self-estimate's outside term: the held-out border's errors carried to the outside by regression.

The held-out border of the sample is synthesized from the sample's inside
and compared with the measurement (`synthesis.enlarge`): per held-out texel
its total error t_p (synthesis error and the sample's own error in
quadrature). Its mean is the outside's error only if the outside is like
the border. Materials whose appearance drifts across the sample (a glossier
region, coarser relief) are not: measured on stone and metal, the border's
error was 25-40% above the outside's. The photographs cover every texel,
so an auxiliary variable computed from them alone is known inside and
outside alike: the regression estimator of survey sampling
(Cochran, Sampling Techniques, ch. 7) corrects the border's mean by the
slope of t on that variable times the difference of its means,

    outside = mean(t) + b (mean of x outside - mean of x on the border),

with b = cov(x, t) / var(x) on the border (b near 0 where x does not
predict the error: then the border's mean stands). x is `photo_contrast`:
the local variation of the photographed radiance, where the synthesis has
the most to get wrong. docs/method.md, "The self-estimate".
"""

import cv2
import numpy as np

__all__ = ["photo_contrast", "regression_outside", "CONTRAST_STRIP_BYTES"]

#: Bytes of one float32 copy of the constraint images' rows that `photo_contrast` reads at once (a strip of
#: rows plus a window's halo above and below; a few such copies live at once).
CONTRAST_STRIP_BYTES = 32 * 2**20


def _box_mean(a, window):
    """Mean over a `window` x `window` box (odd) centred on every texel of a (h, w, c), edges reflected."""
    return cv2.blur(a, (window, window), borderType=cv2.BORDER_REFLECT_101).reshape(a.shape)


def photo_contrast(targets, size, n_rows, eps, window):
    """Per texel (H, W) float32: the RMS over the constraint rows of the standard deviation of the
    photographs' linear radiance exp(log photo) - eps within the `window` x `window` box (odd) around the
    texel, over the box's valid texels (rows with none valid there do not count; no valid row: 0).
    `targets(rows)` returns the log photographs (h, W, m = `n_rows`) and their validity (h, W, m) of a row
    slice of the output's grid (H, W = `size`); strips of CONTRAST_STRIP_BYTES bound the memory."""
    H, W = size
    half = window // 2
    strip_rows = max(1, CONTRAST_STRIP_BYTES // (4 * W * max(1, n_rows)))
    out = np.empty((H, W), np.float32)
    for y in range(0, H, strip_rows):
        y0, y1 = max(0, y - half), min(H, y + strip_rows + half)
        photos, valid = targets(slice(y0, y1))
        v = valid.astype(np.float32)
        lin = (np.exp(np.asarray(photos, np.float32)) - np.float32(eps)) * v
        count = _box_mean(v, window)
        seen = count > 0
        n = np.where(seen, count, 1.0)
        mean = _box_mean(lin, window) / n
        var = np.maximum(_box_mean(lin * lin, window) / n - mean * mean, 0.0) * seen
        rows = np.maximum(seen.sum(axis=2), 1)
        strip = np.sqrt(var.sum(axis=2) / rows)
        out[y : min(H, y + strip_rows)] = strip[y - y0 : y - y0 + min(strip_rows, H - y)]
    return out


def regression_outside(t, x_held, x_outside_mean):
    """The outside's mean error from the held-out texels' errors t (n,) and auxiliary values x_held (n,),
    and the auxiliary variable's mean over the outside: mean(t) + b (x_outside_mean - mean(x_held)), b the
    least-squares slope of t on x_held (0 where x_held does not vary beyond round-off), at least min(t) (no texel of the
    border was better). Returns (estimate, slope)."""
    t = np.asarray(t, np.float64)
    x = np.asarray(x_held, np.float64)
    dx = x - x.mean()
    var = float(dx @ dx)
    # x constant up to round-off: no slope
    slope = float(dx @ (t - t.mean())) / var if var > 1e-12 * float(x @ x) else 0.0
    return max(float(t.mean() + slope * (x_outside_mean - x.mean())), float(t.min())), slope
