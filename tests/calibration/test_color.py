"""Colour: CIEDE2000 against Sharma et al. (2005), colour-space round trips, matrix fits, the real chart."""

import numpy as np
import pytest

from acquisition.raw import decode_linear
from calibration.color import (
    COLORCHECKER24_LAB_D50,
    apply_color_matrix,
    calibrate_color,
    delta_e_2000,
    fit_color_matrix,
    lab_d50_to_rec709,
    lab_to_xyz,
    rec709_to_lab_d50,
    xyz_to_lab,
)

#: The published values have 4 decimals.
DE_TOLERANCE = 1e-4
ROUND_TRIP_TOLERANCE = 1e-10
#: A fit to exactly reachable colours must get (numerically) all the way.
EXACT_FIT_DE = 1e-3
#: Plain cv2.ccm on the same chart (docs/calibration.md): to beat.
REFERENCE_DE = {"linear": 3.11, "affine": 2.43}

#: Sharma, Wu, Dalal (2005), Table 1: L1 a1 b1 L2 a2 b2 dE00, all 34 pairs.
SHARMA_2005 = np.array(
    [
        [50.0000, 2.6772, -79.7751, 50.0000, 0.0000, -82.7485, 2.0425],
        [50.0000, 3.1571, -77.2803, 50.0000, 0.0000, -82.7485, 2.8615],
        [50.0000, 2.8361, -74.0200, 50.0000, 0.0000, -82.7485, 3.4412],
        [50.0000, -1.3802, -84.2814, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, -1.1848, -84.8006, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, -0.9009, -85.5211, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, 0.0000, 0.0000, 50.0000, -1.0000, 2.0000, 2.3669],
        [50.0000, -1.0000, 2.0000, 50.0000, 0.0000, 0.0000, 2.3669],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0009, 7.1792],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0010, 7.1792],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0011, 7.2195],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0012, 7.2195],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0009, -2.4900, 4.8045],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0010, -2.4900, 4.8045],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0011, -2.4900, 4.7461],
        [50.0000, 2.5000, 0.0000, 50.0000, 0.0000, -2.5000, 4.3065],
        [50.0000, 2.5000, 0.0000, 73.0000, 25.0000, -18.0000, 27.1492],
        [50.0000, 2.5000, 0.0000, 61.0000, -5.0000, 29.0000, 22.8977],
        [50.0000, 2.5000, 0.0000, 56.0000, -27.0000, -3.0000, 31.9030],
        [50.0000, 2.5000, 0.0000, 58.0000, 24.0000, 15.0000, 19.4535],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.1736, 0.5854, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.2972, 0.0000, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 1.8634, 0.5757, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.2592, 0.3350, 1.0000],
        [60.2574, -34.0099, 36.2677, 60.4626, -34.1751, 39.4387, 1.2644],
        [63.0109, -31.0961, -5.8663, 62.8187, -29.7946, -4.0864, 1.2630],
        [61.2901, 3.7196, -5.3901, 61.4292, 2.2480, -4.9620, 1.8731],
        [35.0831, -44.1164, 3.7933, 35.0232, -40.0716, 1.5901, 1.8645],
        [22.7233, 20.0904, -46.6940, 23.0331, 14.9730, -42.5619, 2.0373],
        [36.4612, 47.8580, 18.3852, 36.2715, 50.5065, 21.2231, 1.4146],
        [90.8027, -2.0831, 1.4410, 91.1528, -1.6435, 0.0447, 1.4441],
        [90.9257, -0.5406, -0.9208, 88.6381, -0.8985, -0.7239, 1.5381],
        [6.7747, -0.2908, -2.4247, 5.8714, -0.0985, -2.2286, 0.6377],
        [2.0776, 0.0795, -1.1350, 0.9033, -0.0636, -0.5514, 0.9082],
    ]
)


def test_ciede2000_matches_sharma_2005():
    de = delta_e_2000(SHARMA_2005[:, :3], SHARMA_2005[:, 3:6])
    np.testing.assert_allclose(de, SHARMA_2005[:, 6], atol=DE_TOLERANCE)
    np.testing.assert_allclose(delta_e_2000(SHARMA_2005[:, 3:6], SHARMA_2005[:, :3]), de, atol=1e-12)


def test_ciede2000_broadcasts_and_propagates_nan(rng):
    lab = rng.uniform([0, -80, -80], [100, 80, 80], size=(4, 5, 3))
    de = delta_e_2000(lab, lab[0])
    assert de.shape == (4, 5)
    np.testing.assert_allclose(de[0], 0.0, atol=1e-12)
    assert np.all(de[1:] > 0)
    assert np.isnan(delta_e_2000([np.nan, 0, 0], [50, 0, 0]))


def test_colour_space_round_trips(rng):
    rgb = rng.uniform(0.001, 1.0, size=(100, 3))
    np.testing.assert_allclose(lab_d50_to_rec709(rec709_to_lab_d50(rgb)), rgb, atol=ROUND_TRIP_TOLERANCE)
    lab = rng.uniform([1, -60, -60], [99, 60, 60], size=(100, 3))
    np.testing.assert_allclose(xyz_to_lab(lab_to_xyz(lab)), lab, atol=ROUND_TRIP_TOLERANCE)
    np.testing.assert_allclose(rec709_to_lab_d50([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=1e-4)


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_fit_recovers_a_known_matrix(rng, model):
    target = lab_d50_to_rec709(COLORCHECKER24_LAB_D50)
    truth = np.eye(3) + rng.normal(scale=0.2, size=(3, 3))
    if model == "affine":
        truth = np.hstack([truth, rng.normal(scale=0.01, size=(3, 1))])
    # camera colours that the true matrix maps exactly onto the chart
    camera = np.linalg.solve(truth[:, :3], (target - (truth[:, 3] if model == "affine" else 0)).T).T
    fit = fit_color_matrix(camera, model=model)
    assert fit.delta_e_mean < EXACT_FIT_DE
    np.testing.assert_allclose(apply_color_matrix(fit.matrix, camera), target, atol=1e-4)


def test_real_chart_beats_plain_ccm(realdata):
    image = decode_linear(realdata / "raw" / "colorchart.dng")
    cal = calibrate_color(image.rgb, saturated=image.saturated)
    assert cal.outlines.shape == (24, 4, 2)
    for model, reference in REFERENCE_DE.items():
        fit = cal.fits[model]
        assert fit.delta_e.shape == (24,)
        assert fit.delta_e_mean < reference, (model, fit.delta_e_mean)
    # the grey row must come out ordered from white to black: the patch order is the chart's
    grey = apply_color_matrix(cal.fit.matrix, cal.camera_rgb[18:24])[:, 1]
    assert np.all(np.diff(grey) < 0)
