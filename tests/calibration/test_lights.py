"""Lights: sphere fit, highlights, reflection, photometric stereo (fast vs reference), intensities, rays."""

import numpy as np
import pytest

from acquisition.image_files import read_image
from btfcore.directions import dome1_geometry
from btfcore.errors import DataError
from calibration.matte import light_intensities, matte_roughness, matte_shading
from calibration.mirror_sphere import Circle, fit_sphere_mask, highlight_position, mirror_directions, sphere_normals
from calibration.near_field import dome_light_directions, nearest_point_to_rays
from calibration.photometric_stereo import angular_error_deg, matte_sphere_check, photometric_stereo
from tests.calibration.oracles import photometric_stereo_reference

CIRCLE_TOLERANCE_PX = 0.02
HIGHLIGHT_TOLERANCE_PX = 0.05
PS_TOLERANCE = 1e-9
#: arccos near 1 turns rounding (1e-16) into ~1e-6 degrees
SYNTHETIC_NORMAL_DEG = 1e-4
INTENSITY_TOLERANCE = 1e-9
#: the vectorized Oren-Nayar fit against scipy's per pixel, both run to convergence (degrees)
ROUGH_AGREEMENT_DEG = 1e-4
#: noise-free rough sphere: normals recovered to this (degrees), and the Lambertian fit at least this far off
ROUGH_RECOVERY_DEG = 1e-3
LAMBERTIAN_ON_ROUGH_MIN_DEG = 1.0
#: with 2% noise: the share of pixels where both fits agree, and the largest difference of their mean errors
NOISY_AGREEMENT_FRACTION, NOISY_MEAN_ERROR_DEG = 0.95, 0.05
SUPERSAMPLE = 8


def _disc(shape, cx, cy, r):
    """An anti-aliased disc: each pixel's covered fraction by 8x8 supersampling."""
    ys, xs = np.indices((shape[0] * SUPERSAMPLE, shape[1] * SUPERSAMPLE))
    inside = (((xs + 0.5) / SUPERSAMPLE - 0.5 - cx) ** 2 + ((ys + 0.5) / SUPERSAMPLE - 0.5 - cy) ** 2) < r**2
    return inside.reshape(shape[0], SUPERSAMPLE, shape[1], SUPERSAMPLE).mean(axis=(1, 3))


def _random_lights(rng, n):
    d = rng.normal(size=(n, 3)) * [0.5, 0.5, 0.2] + [0, 0, 1]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_sphere_fit_is_subpixel(rng):
    cx, cy, r = 61.3 + rng.random(), 47.8 + rng.random(), 30.0 + 5 * rng.random()
    c = fit_sphere_mask((_disc((100, 130), cx, cy, r) * 255).astype(np.uint8))
    assert abs(c.cx - cx) < CIRCLE_TOLERANCE_PX and abs(c.cy - cy) < CIRCLE_TOLERANCE_PX
    assert abs(c.r - r) < CIRCLE_TOLERANCE_PX
    with pytest.raises(DataError, match="empty"):
        fit_sphere_mask(np.zeros((10, 10), np.uint8))


def test_highlight_is_subpixel_even_when_clipped(rng):
    x0, y0 = 40.0 + rng.random(), 30.0 + rng.random()
    ys, xs = np.indices((64, 80))
    spot = np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * 2.0**2))
    mask = np.ones_like(spot, bool)
    for clip in (1.0, 0.6):
        x, y = highlight_position(np.minimum(spot, clip), mask)
        assert abs(x - x0) < HIGHLIGHT_TOLERANCE_PX and abs(y - y0) < HIGHLIGHT_TOLERANCE_PX


def test_reflection_orthographic_and_perspective(rng):
    circle = Circle(100.0, 80.0, 40.0)
    lights = _random_lights(rng, 6)
    # orthographic: the highlight's normal is the half vector of light and view (0, 0, 1)
    half = lights + [0, 0, 1]
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    highlights = np.stack([circle.cx + circle.r * half[:, 0], circle.cy - circle.r * half[:, 1]], axis=1)
    np.testing.assert_allclose(mirror_directions(highlights, circle), lights, atol=1e-12)
    # a very long focal length is orthographic in the limit
    k = np.array([[1e7, 0, circle.cx], [0, 1e7, circle.cy], [0, 0, 1.0]])
    np.testing.assert_allclose(mirror_directions(highlights, circle, k), lights, atol=1e-4)
    short = mirror_directions(highlights + 30, Circle(130.0, 110.0, 40.0), k * [[1e-4], [1e-4], [1]])
    np.testing.assert_allclose(np.linalg.norm(short, axis=1), 1.0, atol=1e-12)


def _sphere_photos(rng, circle, shape, albedo, roughness=0.0):
    """A matte sphere under 8 random lights of random intensities: (images, lights, intensities, normals, inside)."""
    normals, inside = sphere_normals(circle, shape)
    lights = _random_lights(rng, 8)
    intensities = rng.uniform(0.5, 1.5, size=8)
    shading = np.moveaxis(matte_shading(normals, lights, roughness), -1, 0)
    images = np.where(inside, albedo * intensities[:, None, None] * shading, 0.0)
    return images, lights, intensities, normals, inside


def test_photometric_stereo_matches_reference_and_recovers_a_lambertian_sphere(rng):
    circle = Circle(30.0, 25.0, 20.0)
    images, lights, intensities, normals, inside = _sphere_photos(rng, circle, (52, 61), 0.7)
    fast = photometric_stereo(images, lights, inside, intensities, low=1e-3, high=2.0)
    ref = photometric_stereo_reference(images, lights, inside, intensities, low=1e-3, high=2.0)
    np.testing.assert_allclose(fast[0], ref[0], atol=PS_TOLERANCE, equal_nan=True)
    np.testing.assert_allclose(fast[1], ref[1], atol=PS_TOLERANCE, equal_nan=True)
    err = angular_error_deg(fast[0], normals)[inside]
    assert np.nanmax(err) < SYNTHETIC_NORMAL_DEG and np.mean(np.isfinite(err)) > 0.9
    got = light_intensities(images, lights, circle, low=1e-3, high=2.0)
    np.testing.assert_allclose(got, intensities / intensities.mean(), rtol=INTENSITY_TOLERANCE)
    # random values: every pixel uses its own subset of lights
    noisy, dirs = rng.random((5, 12, 14)), _random_lights(rng, 5)
    m = rng.random((12, 14)) > 0.2
    a = photometric_stereo(noisy, dirs, m, low=0.2, high=0.9)
    b = photometric_stereo_reference(noisy, dirs, m, low=0.2, high=0.9)
    np.testing.assert_allclose(a[0], b[0], atol=PS_TOLERANCE, equal_nan=True)
    assert np.isnan(a[0][~m]).all() and np.isfinite(a[0][m]).any() and np.isnan(a[0][m]).any()


def test_matte_shading_is_oren_nayar_and_lambertian_without_roughness(rng):
    normals = _random_lights(rng, 50)
    dirs = _random_lights(rng, 7)
    np.testing.assert_allclose(matte_shading(normals, dirs), np.clip(normals @ dirs.T, 0, None), atol=1e-15)
    sigma = 0.35
    a, b = 1 - 0.5 * sigma**2 / (sigma**2 + 0.33), 0.45 * sigma**2 / (sigma**2 + 0.09)
    got = matte_shading(normals, dirs, sigma)
    for i, n in enumerate(normals):  # the textbook form, with angles
        tv = np.arccos(n[2])
        for j, l in enumerate(dirs):
            tl = np.arccos(np.clip(n @ l, -1, 1))
            pv, pl = np.array([0, 0, 1.0]) - n * n[2], l - n * (n @ l)
            cos_phi = pv @ pl / (np.linalg.norm(pv) * np.linalg.norm(pl))
            want = max(n @ l, 0) * (a + b * max(0, cos_phi) * np.sin(max(tv, tl)) * np.tan(min(tv, tl)))
            assert got[i, j] == pytest.approx(want, abs=1e-12)


def test_rough_sphere_roughness_intensities_and_photometric_stereo(rng):
    circle, sigma = Circle(14.0, 13.0, 12.0), 0.3
    images, lights, intensities, normals, inside = _sphere_photos(rng, circle, (28, 29), 0.6, sigma)
    found, rms = matte_roughness(images, lights, circle, low=1e-3, high=2.0)
    assert found == sigma and rms[sigma] < 1e-12 < rms[0.0]
    got = light_intensities(images, lights, circle, low=1e-3, high=2.0, roughness=sigma)
    np.testing.assert_allclose(got, intensities / intensities.mean(), rtol=INTENSITY_TOLERANCE)
    fast = photometric_stereo(images, lights, inside, got, low=1e-3, high=2.0, roughness=sigma)
    ref = photometric_stereo_reference(images, lights, inside, got, low=1e-3, high=2.0, roughness=sigma)
    solved = np.isfinite(fast[0][..., 0])
    assert np.array_equal(solved, np.isfinite(ref[0][..., 0])) and solved[inside].mean() > 0.8
    assert np.max(angular_error_deg(fast[0], ref[0])[solved]) < ROUGH_AGREEMENT_DEG
    assert np.max(angular_error_deg(fast[0], normals)[solved]) < ROUGH_RECOVERY_DEG
    lambertian = photometric_stereo(images, lights, inside, got, low=1e-3, high=2.0)
    assert np.mean(angular_error_deg(lambertian[0], normals)[solved]) > LAMBERTIAN_ON_ROUGH_MIN_DEG
    # noisy values: the model's kinks (n.l = 0, n.l = n.v) give some pixels two local minima, so the two
    # methods agree almost everywhere, and equally well overall
    noisy = images * (1 + 0.02 * rng.standard_normal(images.shape))
    a = photometric_stereo(noisy, lights, inside, got, low=1e-3, high=2.0, roughness=sigma)
    b = photometric_stereo_reference(noisy, lights, inside, got, low=1e-3, high=2.0, roughness=sigma)
    assert np.mean(angular_error_deg(a[0], b[0])[solved] < ROUGH_AGREEMENT_DEG) > NOISY_AGREEMENT_FRACTION
    errors = [np.mean(angular_error_deg(x[0], normals)[solved]) for x in (a, b)]
    assert abs(errors[0] - errors[1]) < NOISY_MEAN_ERROR_DEG


def test_rays_and_dome_directions(rng):
    point = rng.normal(size=3)
    origins = rng.normal(size=(5, 3))
    directions = point - origins
    found, distances = nearest_point_to_rays(origins, directions)
    np.testing.assert_allclose(found, point, atol=1e-9)
    np.testing.assert_allclose(distances, 0.0, atol=1e-9)
    with pytest.raises(DataError, match="parallel"):
        nearest_point_to_rays(origins, np.tile([0.0, 0.0, 1.0], (5, 1)))
    geometry = dome1_geometry()
    at_centre = dome_light_directions(geometry.light_positions, np.zeros(3))
    np.testing.assert_allclose(at_centre, geometry.light_positions / geometry.radius_m, atol=1e-12)
    off = dome_light_directions(geometry.light_positions, np.array([[0.05, 0.0, 0.0]]))
    assert off.shape == (1, len(geometry.light_positions), 3)
    assert np.all(angular_error_deg(off[0], at_centre) < 5.0)


def _read(path):
    return read_image(path, gray=True)


def _naive_directions(images, mask):
    """The realdata README's naive method: mask centroid and area, centroid above 90% of the maximum."""
    ys, xs = np.nonzero(mask)
    cx, cy, r = xs.mean(), ys.mean(), np.sqrt(mask.sum() / np.pi)
    out = []
    for img in images:
        img = img * mask
        hy, hx = np.nonzero(img > 0.9 * img.max())
        n = np.array([(hx.mean() - cx) / r, -(hy.mean() - cy) / r, 0.0])
        n[2] = np.sqrt(1 - n[0] ** 2 - n[1] ** 2)
        out.append(2 * n[2] * n - [0, 0, 1])
    return np.array(out)


def _readme_protocol(images, lights, mask):
    """The README's check read literally, written out on its own: (mean, median) error in degrees.

    Grey = mean of RGB on the 8-bit scale; the sphere's own normals from the
    binary mask's centroid and area (orthographic); per pixel, least squares
    over the lights whose value lies in 10..250; equal intensities; the error
    averaged over the mask pixels where the fit was solved (>= 3 lights).
    """
    ys, xs = np.nonzero(mask)
    cx, cy, r = xs.mean(), ys.mean(), np.sqrt(mask.sum() / np.pi)
    nx, ny = (xs - cx) / r, -(ys - cy) / r
    truth = np.stack([nx, ny, np.sqrt(np.clip(1 - nx**2 - ny**2, 0, 1))], axis=1)
    values = np.round(images[:, ys, xs] * 255)
    errors = []
    for k in range(len(xs)):
        use = (values[:, k] >= 10) & (values[:, k] <= 250)
        if use.sum() >= 3:
            g = np.linalg.lstsq(lights[use], values[use, k], rcond=None)[0]
            errors.append(np.degrees(np.arccos(np.clip(g @ truth[k] / np.linalg.norm(g), -1, 1))))
    return float(np.mean(errors)), float(np.median(errors))


#: `matte_sphere_check` and the literal protocol differ only in the circle fit (soft vs binary mask moments)
PROTOCOL_AGREEMENT_DEG = 0.02


def test_real_spheres_photometric_stereo(realdata):
    chrome_mask = _read(realdata / "chrome-sphere" / "chrome.mask.png")
    circle = fit_sphere_mask(chrome_mask)
    inside = chrome_mask >= 0.5
    photos = [_read(realdata / "chrome-sphere" / f"chrome.{i}.png") for i in range(12)]
    lights = mirror_directions(np.array([highlight_position(p, inside) for p in photos]), circle)
    assert np.all(lights[:, 2] > 0.5)
    gray_mask = _read(realdata / "gray-sphere" / "gray.mask.png")
    gray_circle, sel = fit_sphere_mask(gray_mask), gray_mask >= 0.5
    images = np.stack([_read(realdata / "gray-sphere" / f"gray.{i}.png") for i in range(12)])
    intensities = light_intensities(images, lights, gray_circle, sel)
    ours = matte_sphere_check(images, lights, gray_circle, sel, intensities)
    naive_lights = _naive_directions(photos, inside)
    naive = matte_sphere_check(images, naive_lights, gray_circle, sel)
    # our check is the README's protocol: the naive method scored both ways agrees
    literal = _readme_protocol(images, naive_lights, sel)
    assert abs(literal[0] - naive["equal_intensities_mean"]) < PROTOCOL_AGREEMENT_DEG
    assert abs(literal[1] - naive["equal_intensities_median"]) < PROTOCOL_AGREEMENT_DEG
    assert ours["mean"] < naive["equal_intensities_mean"] and ours["median"] < naive["equal_intensities_median"]
    assert ours["equal_intensities_mean"] <= naive["equal_intensities_mean"]
    assert ours["equal_intensities_median"] <= naive["equal_intensities_median"]
    # the grey sphere is rougher than Lambertian: fitted from its own shape, the model explains it better
    roughness, rms = matte_roughness(images, lights, gray_circle, sel)
    rough = matte_sphere_check(
        images,
        lights,
        gray_circle,
        sel,
        light_intensities(images, lights, gray_circle, sel, roughness=roughness),
        roughness,
    )
    print(
        f"grey sphere: Oren-Nayar roughness {roughness} (log RMS {rms[roughness]:.4f}, Lambertian {rms[0.0]:.4f});"
        f" normals {rough['mean']:.2f} / {rough['median']:.2f} deg (mean / median), Lambertian {ours['mean']:.2f}"
        f" / {ours['median']:.2f}, naive {naive['equal_intensities_mean']:.2f} / "
        f"{naive['equal_intensities_median']:.2f}"
    )
    assert 0 < roughness < 0.5 and rms[roughness] < rms[0.0]
    assert rough["mean"] < ours["mean"] and rough["median"] < ours["median"]
