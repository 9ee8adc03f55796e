"""Colour: colour-science's conversions and CIEDE2000 against Sharma et al. (2005) and against our former
numpy code (tests/calibration/_color_reference.py), the fits, leave-one-patch-out, the real chart."""

import numpy as np
import pytest

from acquisition.raw import decode_linear
from calibration.color import (
    COLOR_MODELS,
    COLORCHECKER24_LAB_D50,
    DEFAULT_COLOR_MODEL,
    apply_color_matrix,
    calibrate_color,
    delta_e_2000,
    fit_color_matrix,
    grey_ramp,
    lab_d50_to_rec709,
    leave_one_out_delta_e,
    rec709_to_lab_d50,
)
from tests.calibration import _color_reference as ours

#: The published values have 4 decimals.
DE_TOLERANCE = 1e-4
#: colour-science's CIEDE2000 and ours are the same formula, term by term.
SAME_FORMULA_TOLERANCE = 1e-10
ROUND_TRIP_TOLERANCE = 1e-10
#: colour-science takes the white points from the CIE xy chromaticities and derives the Rec.709 matrix
#: from them; ours had ASTM E308's 5-decimal white points and a 7-decimal matrix. Measured on 1000 seeded
#: colours in [-0.05, 1.2]: at most 0.017 in L*, a*, b*, 0.0064 Delta E 2000; back to RGB 3.2e-4.
CONVENTION_LAB_TOLERANCE = 0.03
CONVENTION_RGB_TOLERANCE = 1e-3
CONVENTION_DE_TOLERANCE = 0.01
#: A line through exact points comes back to rounding.
GREY_LINE_TOLERANCE = 1e-12
#: A fit to exactly reachable colours must get (numerically) all the way.
EXACT_FIT_DE = 1e-3
#: The BFGS fit (vectorized gradient) against our former BFGS + Nelder-Mead fit: the same optimum.
FIT_AGREEMENT_DE = 1e-3
#: Plain cv2.ccm on the same chart (docs/calibration.md): to beat in-sample.
REFERENCE_DE = {"linear": 3.11, "affine": 2.43}
#: The real chart's leave-one-patch-out mean Delta E of the default model (2.77 measured): a regression bound.
REAL_CHART_LOO_BOUND = 2.85
#: Leave-one-out means closer than this are a tie (root-polynomial 2.77, affine 2.73 on the real chart).
LOO_TIE_DE = 0.05
#: The real chart's neutral patches seen by the camera (measured offsets R/G/B -0.3/+1.3/+1.8 % of the white
#: patch): the offset that `calibrate color` warns about is there.
REAL_CHART_GREY_OFFSET_MIN = 0.01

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
    np.testing.assert_allclose(ours.delta_e_2000(SHARMA_2005[:, :3], SHARMA_2005[:, 3:6]), de, atol=DE_TOLERANCE)


def test_ciede2000_is_our_former_formula(rng):
    lab1 = rng.uniform([0, -100, -100], [100, 100, 100], size=(2000, 3))
    lab2 = rng.uniform([0, -100, -100], [100, 100, 100], size=(2000, 3))
    lab1[:100, 1:] = 0.0  # achromatic: hue 0 by convention
    lab2[50:150, 1:] = 0.0
    lab2[200:300] = lab1[200:300] * [1, -1, -1]  # opposite hues: the mean hue across 0/360 degrees
    np.testing.assert_allclose(delta_e_2000(lab1, lab2), ours.delta_e_2000(lab1, lab2), atol=SAME_FORMULA_TOLERANCE)


def test_ciede2000_broadcasts_and_propagates_nan(rng):
    lab = rng.uniform([0, -80, -80], [100, 80, 80], size=(4, 5, 3))
    de = delta_e_2000(lab, lab[0])
    assert de.shape == (4, 5)
    np.testing.assert_allclose(de[0], 0.0, atol=1e-12)
    assert np.all(de[1:] > 0)
    assert np.isnan(delta_e_2000([np.nan, 0, 0], [50, 0, 0]))


def test_conversions_match_our_former_ones(rng):
    rgb = rng.uniform(-0.05, 1.2, size=(1000, 3))
    lab = rec709_to_lab_d50(rgb)
    np.testing.assert_allclose(lab, ours.rec709_to_lab_d50(rgb), atol=CONVENTION_LAB_TOLERANCE)
    np.testing.assert_allclose(delta_e_2000(lab, ours.rec709_to_lab_d50(rgb)), 0.0, atol=CONVENTION_DE_TOLERANCE)
    lab = rng.uniform([0, -100, -100], [100, 100, 100], size=(1000, 3))
    np.testing.assert_allclose(lab_d50_to_rec709(lab), ours.lab_d50_to_rec709(lab), atol=CONVENTION_RGB_TOLERANCE)


def test_colour_space_round_trips(rng):
    rgb = rng.uniform(0.001, 1.0, size=(100, 3))
    np.testing.assert_allclose(lab_d50_to_rec709(rec709_to_lab_d50(rgb)), rgb, atol=ROUND_TRIP_TOLERANCE)
    lab = rng.uniform([1, -60, -60], [99, 60, 60], size=(100, 3))
    np.testing.assert_allclose(rec709_to_lab_d50(lab_d50_to_rec709(lab)), lab, atol=ROUND_TRIP_TOLERANCE)
    np.testing.assert_allclose(rec709_to_lab_d50([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=1e-4)


def _reachable(rng, model, n):
    """Camera colours (n, 3), a true matrix of `model` and the CIELAB D50 colours (n, 3) it maps them to."""
    camera = rng.uniform(0.02, 1.0, size=(n, 3))
    shape = COLOR_MODELS[model]
    truth = np.hstack([np.eye(3), np.zeros((3, shape[1] - 3))]) + rng.normal(scale=0.05, size=shape)
    return camera, truth, rec709_to_lab_d50(apply_color_matrix(truth, camera))


@pytest.mark.parametrize("model", list(COLOR_MODELS))
def test_fit_recovers_a_known_matrix(rng, model):
    camera, truth, lab = _reachable(rng, model, 24)
    fit = fit_color_matrix(camera, lab, model=model)
    assert fit.matrix.shape == COLOR_MODELS[model]
    assert fit.delta_e_mean < EXACT_FIT_DE
    np.testing.assert_allclose(apply_color_matrix(fit.matrix, camera), apply_color_matrix(truth, camera), atol=1e-4)


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_fit_reaches_our_former_fit(rng, model):
    """Noisy chart colours: the colour-science fit reaches the optimum of our former fit (judged by the same
    colour-science Delta E: the two conventions differ by up to 0.0064)."""
    truth = np.eye(3) + rng.normal(scale=0.2, size=(3, 3))
    camera = np.linalg.solve(truth, lab_d50_to_rec709(COLORCHECKER24_LAB_D50).T).T
    camera *= 1.0 + rng.normal(scale=0.03, size=camera.shape)
    fit = fit_color_matrix(camera, model=model)
    former, _ = ours.fit_color_matrix(camera, COLORCHECKER24_LAB_D50, model=model)
    former_de = delta_e_2000(rec709_to_lab_d50(apply_color_matrix(former, camera)), COLORCHECKER24_LAB_D50)
    assert fit.delta_e_mean < former_de.mean() + FIT_AGREEMENT_DE, (fit.delta_e_mean, former_de.mean())


def test_root_polynomial_commutes_with_exposure(rng):
    matrix = np.hstack([np.eye(3), np.zeros((3, 3))]) + rng.normal(scale=0.1, size=(3, 6))
    rgb = rng.uniform(0.0, 1.0, size=(50, 3))
    np.testing.assert_allclose(apply_color_matrix(matrix, 7.5 * rgb), 7.5 * apply_color_matrix(matrix, rgb))
    np.testing.assert_allclose(apply_color_matrix(matrix, np.zeros(3)), 0.0)
    with pytest.raises(ValueError, match="3x3, 3x4 or 3x6"):
        apply_color_matrix(np.zeros((3, 5)), rgb)


def test_leave_one_out_on_reachable_colours_and_clipped_patches(rng):
    camera, _, lab = _reachable(rng, "linear", 8)
    weights = np.ones(len(camera))
    weights[3] = 0.0
    loo = leave_one_out_delta_e(camera, lab, "linear", weights)
    assert np.isnan(loo[3])
    np.testing.assert_allclose(np.delete(loo, 3), 0.0, atol=EXACT_FIT_DE)


def test_grey_ramp_recovers_a_known_offset(rng):
    """Neutral patches seen as gain * Y + offset per channel: the offset (as a fraction of the white patch's
    value) comes back and the residual is zero; the colour patches do not enter."""
    y = ours.lab_to_xyz(COLORCHECKER24_LAB_D50)[18:24, 1]  # Y depends on L* alone
    gain, offset = rng.uniform(0.5, 2.0, 3), rng.uniform(-0.01, 0.03, 3)
    camera = rng.uniform(0.0, 1.0, (24, 3))
    camera[18:24] = y[:, None] * gain + offset
    ramp = grey_ramp(camera)
    np.testing.assert_allclose(ramp.offset, offset / camera[18], atol=GREY_LINE_TOLERANCE)
    np.testing.assert_allclose(ramp.residual, 0.0, atol=GREY_LINE_TOLERANCE)


def test_real_chart_leave_one_out(realdata):
    image = decode_linear(realdata / "raw" / "colorchart.dng")
    cal = calibrate_color(image.rgb, saturated=image.saturated)
    assert cal.outlines.shape == (24, 4, 2) and not cal.clipped.any()
    assert cal.fit.model == DEFAULT_COLOR_MODEL
    rows = ["patch " + " ".join(f"{m + ' in':>21s} {m + ' loo':>21s}" for m in COLOR_MODELS)]
    for i in range(24):
        rows.append(
            f"{i + 1:5d} "
            + " ".join(f"{cal.fits[m].delta_e[i]:21.2f} {cal.delta_e_loo[m][i]:21.2f}" for m in COLOR_MODELS)
        )
    loo = cal.delta_e_mean_leave_one_out_by_model
    rows.append(" mean " + " ".join(f"{cal.fits[m].delta_e_mean:21.2f} {loo[m]:21.2f}" for m in COLOR_MODELS))
    grey = cal.grey
    rows.append("neutral patches (19 white .. 24 black): departure from the line camera = gain * Y + offset, %")
    rows += [f"{19 + i:5d} " + " ".join(f"{100 * v:+6.1f}" for v in grey.residual[i]) for i in range(6)]
    rows.append(" offset R/G/B, % of white: " + " ".join(f"{100 * v:+.2f}" for v in grey.offset))
    table = "\n".join(rows)
    print("\nDelta E 2000 per patch, in-sample and leave-one-patch-out:\n" + table)
    assert np.max(grey.offset) > REAL_CHART_GREY_OFFSET_MIN and len(cal.warnings) == 1, table
    for model, reference in REFERENCE_DE.items():
        assert cal.fits[model].delta_e_mean < reference, (model, table)
    # the default has the lowest leave-one-out figure (within a tie), and that figure has not grown
    assert loo[DEFAULT_COLOR_MODEL] <= min(loo.values()) + LOO_TIE_DE, table
    assert cal.delta_e_mean_leave_one_out < REAL_CHART_LOO_BOUND, table
    # the grey row must come out ordered from white to black: the patch order is the chart's
    greys = apply_color_matrix(cal.fit.matrix, cal.camera_rgb[18:24])[:, 1]
    assert np.all(np.diff(greys) < 0)
