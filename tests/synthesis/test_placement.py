"""The photographs' agreement with the sample at every placement, against a plain loop."""

import numpy as np
import pytest

import synthesis.placement as placement
from synthesis.placement import placement_correlation, search_window

#: float64 FFT correlation and box sums against the loop's direct sums.
ATOL = 1e-9


def reference_scores(photos, valid, c_sample):
    """Per placement (y, x) the variance-weighted mean over rows of the correlation, by a plain loop."""
    Y, X, m = photos.shape
    h, w, _ = c_sample.shape
    p = photos.astype(np.float64).copy()
    for r in range(m):
        p[..., r][~valid[..., r]] = p[..., r][valid[..., r]].mean()
    c = c_sample - c_sample.mean(axis=(0, 1))
    var_c = (c**2).mean(axis=(0, 1))
    scores = np.empty((Y - h + 1, X - w + 1))
    for y in range(Y - h + 1):
        for x in range(X - w + 1):
            window = p[y : y + h, x : x + w]
            rho = [
                np.mean((window[..., r] - window[..., r].mean()) * c[..., r]) / np.sqrt(window[..., r].var() * var_c[r])
                for r in range(m)
            ]
            scores[y, x] = np.dot(rho, var_c) / var_c.sum()
    return scores


def test_the_correlation_at_every_placement_is_the_loop_s(rng):
    photos = rng.normal(size=(23, 27, 4))
    valid = rng.random(photos.shape) > 0.1
    c_sample = rng.normal(size=(9, 11, 4))
    c_sample[..., 2] *= 3  # rows with different variance weigh differently
    photos[5:14, 7:18] += 2 * c_sample  # the sample lies at x = 7, y = 5
    scores = reference_scores(photos, valid, c_sample)
    for at in ((7, 5), (0, 0), (16, 14)):
        found = placement_correlation(photos, valid, c_sample, at)
        assert found["factor"] == 1
        assert found["at"] == pytest.approx(scores[at[1], at[0]], abs=ATOL)
        assert found["best"] == pytest.approx(scores.max(), abs=ATOL)
        assert found["best_at"] == (7, 5)


def test_large_windows_are_searched_area_averaged(rng, monkeypatch):
    monkeypatch.setattr(placement, "MAX_SEARCH_SIDE", 20)
    c_sample = rng.normal(size=(16, 16, 3))
    photos = rng.normal(size=(40, 40, 3))
    photos[8:24, 20:36] += 3 * c_sample
    found = placement_correlation(photos, np.ones(photos.shape, bool), c_sample, (20, 8))
    assert found["factor"] == 2 and found["best_at"] == (20, 8) and found["best"] > 0.9


def test_a_sample_without_texture_is_not_judged(rng):
    found = placement_correlation(rng.normal(size=(20, 20, 3)), np.ones((20, 20, 3), bool), np.ones((8, 8, 3)), (4, 4))
    assert found["at"] is None and found["best"] is None


def test_the_search_window_is_one_sample_size_around_the_sample_clipped_to_the_output():
    assert search_window((256, 300), (64, 32), (100, 10)) == (slice(0, 138), slice(68, 164))
