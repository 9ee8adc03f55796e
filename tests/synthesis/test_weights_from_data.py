"""The estimators behind `auto` and the self-estimate, each against a plain reference on seeded inputs."""

import numpy as np

from synthesis.btf import BTFWriter, CompressedBTF
from synthesis.enlarge import (
    abrdf_errors,
    band_gain,
    blend_noise_from_residuals,
    error_covariance,
    finite_box,
    mix_weights,
    sample_errors,
)
from synthesis.evaluate import abrdf_rmse

#: The decoded per-texel errors and `synthesis.evaluate.abrdf_rmse` (float32 files) agree this closely.
DECODE_RTOL = 1e-4
#: A grid search over the mix and the closed form agree within the grid's step.
GRID_STEP = 1e-3
#: Over many seeded bands without a true gain, the gain exceeds two of its standard errors about as often as a
#: normal variable exceeds 2 (2.3%): at most this often.
FALSE_GAIN_RATE = 0.06


def test_mix_weights_minimize_the_mixed_error(rng):
    e1 = rng.normal(size=(500, 8))
    e2 = 0.5 * e1 + rng.normal(scale=0.7, size=(500, 8))  # correlated errors
    alpha, beta = mix_weights(e1, e2)
    grid = np.arange(0.0, 1.0 + GRID_STEP / 2, GRID_STEP)
    cost = [((t * e1 + (1 - t) * e2) ** 2).sum() for t in grid]
    assert abs(alpha - grid[int(np.argmin(cost))]) <= GRID_STEP and alpha + beta == 1.0
    assert mix_weights(e1, 3 * e1)[0] == 1.0 and mix_weights(3 * e1, e1)[0] == 1e-3


def test_blend_noise_is_the_rms_residual_per_row(rng):
    photo, model = rng.normal(size=(300, 6)), rng.normal(size=(300, 6))
    valid = rng.random((300, 6)) < 0.8
    valid[:, 5] = False
    noise = blend_noise_from_residuals(photo, model, valid, floor=1e-3)
    for r in range(5):
        v = valid[:, r]
        assert np.isclose(noise[r], np.sqrt(((photo[v, r] - model[v, r]) ** 2).mean()))
    assert np.isclose(noise[5], np.sqrt(((photo - model)[valid] ** 2).mean()))
    assert (blend_noise_from_residuals(model, model, valid, floor=0.01) == 0.01).all()


def test_error_covariance_is_the_shrunk_second_moment(rng):
    e = rng.normal(size=(40, 5)) + 0.3
    c = error_covariance(e)
    plain = sum(np.outer(v, v) for v in e) / 40
    s = 5 / 45
    np.testing.assert_allclose(c, (1 - s) * plain + s * np.diag(np.diag(plain)), atol=1e-12)


def _write(path, U, z, eps):
    n_v, n_l = U.shape[:2]
    dirs = np.array([[0, 0, 1.0], [0.5, 0, np.sqrt(0.75)]])[:n_v]
    with BTFWriter(path, U, z.shape[:2], dirs, dirs, eps) as w:
        w.SV[:] = np.moveaxis(z, 2, 0)
    return CompressedBTF(path)


def test_abrdf_errors_match_the_evaluation(tmp_path, rng):
    k = 6
    U = rng.normal(scale=0.3, size=(2, 2, 3, k)).astype(np.float32)
    z = rng.normal(size=(9, 7, k)).astype(np.float32)
    z_ref = (z + rng.normal(scale=0.2, size=z.shape)).astype(np.float32)
    eps = 1e-3
    errors = abrdf_errors(U, eps, z.reshape(-1, k), z_ref.reshape(-1, k))
    expected = abrdf_rmse(
        _write(tmp_path / "a.btf", U, z, eps), _write(tmp_path / "b.btf", U, z_ref, eps), progress=False
    )
    np.testing.assert_allclose(errors.mean(), expected["abrdf_rmse"], rtol=DECODE_RTOL)


def test_finite_box_keeps_every_radiance_finite(rng):
    U = rng.normal(scale=3.0, size=(3, 3, 3, 4))
    z = rng.normal(size=(50, 4))
    low, high = finite_box(U, z, max_log=60.0)
    flat = z.reshape(-1, 4)
    assert (low <= flat.min(axis=0)).all() and (high >= flat.max(axis=0)).all()
    corners = np.array(np.meshgrid(*zip(low, high))).reshape(4, -1).T
    assert np.abs(corners @ U.reshape(-1, 4).T).max() <= 60.0 + 1e-9


def test_band_gain_is_the_mean_with_the_standard_error_of_tile_means(rng):
    h, w, b = 20, 13, 4
    err, new = rng.random(h * w), rng.random(h * w)
    gain, se = band_gain(err, new, np.ones((h, w), bool), b)
    d = (err - new).reshape(h, w)
    means = [d[y : y + b, x : x + b].mean() for y in range(0, h - b + 1, b) for x in range(0, w - b + 1, b)]
    assert np.isclose(gain, d.mean()) and np.isclose(se, np.std(means, ddof=1) / np.sqrt(len(means)))
    narrow = (err - new)[: 2 * h].reshape(h, 2)  # a band narrower than a tile: tiles as wide as the band
    means = [narrow[y : y + b].mean() for y in range(0, h - b + 1, b)]
    se_narrow = band_gain(err[: 2 * h], new[: 2 * h], np.ones((h, 2), bool), b)[1]
    assert np.isclose(se_narrow, np.std(means, ddof=1) / np.sqrt(len(means)))


def test_band_gain_of_a_border_counts_the_tiles_wholly_inside_it(rng):
    h, w, ring, b = 24, 32, 8, 4
    mask = np.ones((h, w), bool)
    mask[ring:-ring, ring:-ring] = False
    err, new = rng.random(mask.sum()), rng.random(mask.sum())
    gain, se = band_gain(err, new, mask, b)
    d = np.zeros((h, w))
    d[mask] = err - new
    means = [
        d[y : y + b, x : x + b].mean()
        for y in range(0, h, b)
        for x in range(0, w, b)
        if mask[y : y + b, x : x + b].all()
    ]
    assert len(means) == (h * w - (h - 2 * ring) * (w - 2 * ring)) // b**2
    assert np.isclose(gain, (err - new).mean()) and np.isclose(se, np.std(means, ddof=1) / np.sqrt(len(means)))
    thin = np.zeros((h, w), bool)
    thin[:, :2] = True  # thinner than a tile: tiles halved until two fit
    assert np.isfinite(band_gain(err[: thin.sum()], new[: thin.sum()], thin, b)[1])


def test_band_gain_rarely_sees_a_gain_in_correlated_noise(rng):
    # per-tile offsets (texels that copy the same patches err together) and texel noise, no true gain
    h, w, b, trials = 64, 16, 8, 400
    false = 0
    for _ in range(trials):
        offsets = np.kron(rng.normal(size=(h // b, w // b)), np.ones((b, b)))
        d = (offsets + rng.normal(size=(h, w))).ravel()
        gain, se = band_gain(d, np.zeros_like(d), np.ones((h, w), bool), b)
        false += gain > 2 * se
        naive = d.std() / np.sqrt(d.size)  # texels taken as independent: far too small here
    assert false / trials <= FALSE_GAIN_RATE and naive < se / 2


def test_sample_errors_are_per_texel_rms_of_the_linear_residual(rng):
    photo, model = rng.normal(scale=0.5, size=(50, 7)), rng.normal(scale=0.5, size=(50, 7))
    valid = rng.random((50, 7)) < 0.7
    valid[3] = False
    errors = sample_errors(photo, model, valid)
    for t in range(50):
        if t != 3:
            v = valid[t]
            assert np.isclose(errors[t], np.sqrt(((np.exp(photo[t, v]) - np.exp(model[t, v])) ** 2).mean()))
    assert np.isclose(errors[3], np.delete(errors, 3).mean())
