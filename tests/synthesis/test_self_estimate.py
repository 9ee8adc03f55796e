import numpy as np
import pytest

import synthesis.self_estimate
from synthesis.self_estimate import photo_contrast, regression_outside

#: float32 box filters against the float64 loop.
CONTRAST_RTOL = 1e-4


def _reference_contrast(photos, valid, eps, window):
    """The loop `photo_contrast` stands for: per texel and row, the standard deviation of the linear
    radiance over the valid texels of the box (edges reflected without repeating the edge texel)."""
    half = window // 2
    lin = np.exp(photos.astype(np.float64)) - eps
    pad = lambda a: np.pad(a, ((half, half), (half, half), (0, 0)), mode="reflect")
    lin_p, valid_p = pad(lin), pad(valid)
    H, W, m = photos.shape
    out = np.zeros((H, W))
    for y in range(H):
        for x in range(W):
            box, ok = lin_p[y : y + window, x : x + window], valid_p[y : y + window, x : x + window]
            variances = [box[..., r][ok[..., r]].var() for r in range(m) if ok[..., r].any()]
            out[y, x] = np.sqrt(np.mean(variances)) if variances else 0.0
    return out


def test_photo_contrast_is_the_local_standard_deviation_over_valid_texels(rng, monkeypatch):
    H, W, m, eps, window = 23, 17, 5, 0.01, 5
    photos = rng.normal(-1.0, 0.5, size=(H, W, m)).astype(np.float32)
    valid = rng.random((H, W, m)) > 0.2
    valid[:6, :6, :] = False  # a corner with no valid row: contrast 0
    # strips of 3 rows: every strip boundary is crossed by the box
    monkeypatch.setattr(synthesis.self_estimate, "CONTRAST_STRIP_BYTES", 4 * W * m * 3)
    got = photo_contrast(lambda rows: (photos[rows], valid[rows]), (H, W), m, eps, window)
    expected = _reference_contrast(photos, valid, eps, window)
    np.testing.assert_allclose(got, expected, rtol=CONTRAST_RTOL, atol=1e-6)
    assert got[0, 0] == 0 and got.dtype == np.float32
    one = photo_contrast(lambda rows: (photos[rows, :, :1], valid[rows, :, :1]), (H, W), 1, eps, window)
    np.testing.assert_allclose(
        one, _reference_contrast(photos[..., :1], valid[..., :1], eps, window), rtol=CONTRAST_RTOL, atol=1e-6
    )


def test_regression_outside_is_the_least_squares_correction(rng):
    x = rng.random(500)
    t = 0.02 + 0.1 * x + rng.normal(0, 0.005, 500)
    est, slope = regression_outside(t, x, 0.8)
    b, a = np.polyfit(x, t, 1)
    assert slope == pytest.approx(b) and est == pytest.approx(a + b * 0.8)
    # outside whose x is higher than the border's: the correction gets nearer to the truth than the mean
    truth_outside = 0.02 + 0.1 * 0.8
    assert abs(est - truth_outside) < 0.2 * abs(t.mean() - truth_outside)
    # where x does not vary or predicts nothing, the border's mean stands
    assert regression_outside(t, np.full(500, 0.3), 0.9) == (pytest.approx(t.mean()), 0.0)
    unrelated = rng.random(500)
    est_u, _ = regression_outside(t, unrelated, unrelated.mean())
    assert est_u == pytest.approx(t.mean())
    # never below the border's best texel
    assert regression_outside(t, x, -50.0)[0] == pytest.approx(t.min())
