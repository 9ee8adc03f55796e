"""Colour calibration: find the ColorChecker Classic 24, fit a colour correction, CIEDE2000.

The chart is found by `cv2.mcc` on an 8-bit tone-mapped copy; the patch
colours are taken from the LINEAR image inside the detected patch outlines.
A 3x3 matrix, a 3x4 affine matrix or a 3x6 root-polynomial matrix (Finlayson,
Mackiewicz and Hurlbert 2015) maps those linear camera colours to linear
Rec.709 / sRGB primaries (D65), fitted to minimize the mean CIEDE2000 to the
chart's published CIELAB D50 values. Colour conversions, the Bradford
adaptation D65 -> D50, CIEDE2000 and the root-polynomial expansion are
colour-science's (`colour`).

Method and measured figures: docs/calibration.md.
"""

import functools
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import minimize

from btfcore.errors import DataError, InputError

__all__ = [
    "COLORCHECKER24_LAB_D50",
    "COLOR_MODELS",
    "DEFAULT_COLOR_MODEL",
    "ColorFit",
    "ColorCalibration",
    "delta_e_2000",
    "rec709_to_lab_d50",
    "lab_d50_to_rec709",
    "find_colorchecker",
    "patch_colors",
    "GreyRamp",
    "grey_ramp",
    "fit_color_matrix",
    "leave_one_out_delta_e",
    "apply_color_matrix",
    "calibrate_color",
]

#: ColorChecker Classic 24, CIELAB D50 / 2 degrees, X-Rite's 2005 values (the set cv2.ccm
#: calls COLORCHECKER_MACBETH), patches in reading order from dark skin to black.
COLORCHECKER24_LAB_D50 = np.array(
    [
        [37.986, 13.555, 14.059],
        [65.711, 18.130, 17.810],
        [49.927, -4.880, -21.925],
        [43.139, -13.095, 21.905],
        [55.112, 8.844, -25.399],
        [70.719, -33.397, -0.199],
        [62.661, 36.067, 57.096],
        [40.020, 10.410, -45.964],
        [51.124, 48.239, 16.248],
        [30.325, 22.976, -21.587],
        [72.532, -23.709, 57.255],
        [71.941, 19.363, 67.857],
        [28.778, 14.179, -50.297],
        [55.261, -38.342, 31.370],
        [42.101, 53.378, 28.190],
        [81.733, 4.039, 79.819],
        [51.935, 49.986, -14.574],
        [51.038, -28.631, -28.638],
        [96.539, -0.425, 1.186],
        [81.257, -0.638, -0.335],
        [66.766, -0.734, -0.504],
        [50.867, -0.153, -0.270],
        [35.656, -0.421, -1.231],
        [20.461, -0.079, -0.973],
    ]
)

#: Colour models and the shape of their matrix. "linear": 3x3 (keeps black at black, commutes with
#: exposure); "affine": 3x4 (an offset: neither); "root-polynomial": 3x6 on the Finlayson (2015) degree-2
#: root-polynomial terms (R, G, B, sqrt(RG), sqrt(GB), sqrt(RB)), which also keeps black at black and
#: commutes with exposure.
COLOR_MODELS = {"linear": (3, 3), "affine": (3, 4), "root-polynomial": (3, 6)}
#: The model `calibrate color` stores: tied for the lowest mean leave-one-patch-out Delta E on the real chart
#: (2.77, the affine 2.73; docs/calibration.md), and unlike the affine exposure-invariant.
DEFAULT_COLOR_MODEL = "root-polynomial"


@functools.cache
def _colour():
    """colour-science, imported on first use: its import takes about a second of CPU, which every process
    that imports this module only to apply a stored matrix (`reprojection.assemble`, so every `btfdome`
    command and the run's assemble stage) would pay for nothing."""
    with warnings.catch_warnings():
        # colour-science announces at import that its plotting needs matplotlib, which we do not use
        warnings.filterwarnings("ignore", message='"Matplotlib" related API', category=Warning)
        import colour
        import colour.characterisation
    return colour


class _Spaces(NamedTuple):
    d50: np.ndarray
    srgb: object
    rec709_to_xyz_d50: np.ndarray


@functools.cache
def _spaces():
    """The D50 white point (xy); Rec.709 / sRGB with both matrices derived from its primaries and white point
    (IEC 61966-2-1's 4-decimal matrices, colour-science's default, are not each other's inverse: round trips
    off by 6e-5); linear Rec.709 -> XYZ D50 (Bradford), one matrix for the fit's inner loop."""
    colour = _colour()
    d50 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]
    srgb = colour.RGB_COLOURSPACES["sRGB"].copy()
    srgb.use_derived_transformation_matrices(True)
    adaptation = colour.adaptation.matrix_chromatic_adaptation_VonKries(
        colour.xy_to_XYZ(srgb.whitepoint), colour.xy_to_XYZ(d50), transform="Bradford"
    )
    return _Spaces(d50, srgb, adaptation @ srgb.matrix_RGB_to_XYZ)


#: Fraction (linear size) of each detected patch outline whose pixels are averaged. On the real chart
#: (`raw/colorchart.dng`, 2x views of the outlines in docs/calibration.md) cv2.mcc's outlines lie inside the
#: patches, about 10 px from their blurred borders, so 0.9 of an outline stays on the patch's flat part
#: and averages 2.25 times as many pixels as 0.6 did.
PATCH_INNER_FRACTION = 0.9
#: The chart's six neutral patches, white to black, in `COLORCHECKER24_LAB_D50` order.
NEUTRAL_PATCHES = slice(18, 24)
#: An additive offset in the neutral patches beyond this fraction of the white patch's value (in any
#: channel) is reported: flare or a black level that does not match the sensor's, which no colour matrix
#: can remove (the real chart: -0.3 % red, +1.3 % green, +1.8 % blue, see docs/calibration.md).
GREY_OFFSET_WARNING = 0.01
#: BFGS stopping tolerance on the gradient norm (mean Delta E per scaled matrix entry) and iteration cap.
_FIT_GTOL, _FIT_MAXITER = 1e-6, 2000
#: Forward-difference step for the gradient, relative to max(1, |entry|) of the scaled matrix.
_FIT_STEP = 1.5e-8


def rec709_to_lab_d50(rgb):
    """Linear Rec.709 RGB (..., 3), white = 1 -> CIELAB D50 (..., 3) via Bradford adaptation (colour-science)."""
    colour, s = _colour(), _spaces()
    return colour.XYZ_to_Lab(colour.RGB_to_XYZ(rgb, s.srgb, s.d50, "Bradford"), s.d50)


def lab_d50_to_rec709(lab):
    """CIELAB D50 (..., 3) -> linear Rec.709 RGB (..., 3); inverse of `rec709_to_lab_d50`."""
    colour, s = _colour(), _spaces()
    return colour.XYZ_to_RGB(colour.Lab_to_XYZ(lab, s.d50), s.srgb, s.d50, "Bradford")


def delta_e_2000(lab1, lab2):
    """CIEDE2000 (Sharma, Wu and Dalal 2005) between CIELAB arrays (..., 3), broadcast; returns (...)."""
    return _colour().difference.delta_E_CIE2000(lab1, lab2)


def _tone_map(linear):
    """8-bit BGR display copy for the detector: scaled to the 99.5th percentile, gamma 1/2.2."""
    top = float(np.percentile(linear, 99.5))
    if not np.isfinite(top) or top <= 0:
        raise DataError("the image is black or not finite; no colour chart can be found in it")
    display = np.clip(linear[..., ::-1] / top, 0.0, 1.0) ** (1.0 / 2.2)
    return (display * 255.0 + 0.5).astype(np.uint8)


def find_colorchecker(linear):
    """Patch outlines (24, 4, 2) in pixels (x, y) of a ColorChecker Classic 24 in linear RGB (H, W, 3).

    Patches in the chart's reading order (the order of `COLORCHECKER24_LAB_D50`).
    Raises `DataError` when no chart is found.
    """
    detector = cv2.mcc.CCheckerDetector.create()
    detector.setColorChartType(cv2.mcc.MCC24)
    if not detector.process(_tone_map(np.asarray(linear, dtype=np.float32)), 1):
        raise DataError("no ColorChecker Classic 24 found in the image; the whole chart must be visible")
    checker = detector.getBestColorChecker()
    outlines = np.asarray(checker.getColorCharts(), dtype=np.float64).reshape(24, 4, 2)
    return outlines


def patch_colors(linear, outlines, saturated=None, inner=PATCH_INNER_FRACTION):
    """Mean linear colour (24, 3) and clipped flags (24,) of the patches, from their central part.

    Each outline (4, 2) is shrunk towards its centre to `inner` of its size;
    the mean over the pixels inside is taken. A patch with any pixel marked in
    `saturated` (H, W) bool (e.g. `acquisition.raw.RawImage.saturated`) is flagged clipped.
    """
    linear = np.asarray(linear, dtype=np.float32)
    saturated = np.zeros(linear.shape[:2], bool) if saturated is None else np.asarray(saturated, dtype=bool)
    colors, clipped = np.zeros((len(outlines), 3)), np.zeros(len(outlines), bool)
    for i, quad in enumerate(outlines):
        centre = quad.mean(axis=0)
        q = centre + inner * (quad - centre)
        mask = np.zeros(linear.shape[:2], np.uint8)
        # fixed point with 4 fractional bits: the outline keeps its sub-pixel position
        cv2.fillConvexPoly(mask, np.round(q * 16).astype(np.int32), 1, shift=4)
        pixels = linear[mask > 0]
        if len(pixels) == 0:
            raise DataError(f"colour patch {i + 1} covers no pixels; the chart is too small in the image")
        colors[i] = pixels.mean(axis=0)
        clipped[i] = bool(np.any(saturated[mask > 0]))
    return colors, clipped


@dataclass(frozen=True)
class GreyRamp:
    """Per channel, the line camera = gain * Y + offset through the neutral patches (Y: their reference
    luminance, white = 1). `offset` (3,) as a fraction of the white patch's camera value; `residual` (6, 3)
    each neutral patch's departure from the line relative to its own value, white to black. A camera that
    sees the greys as neutral, without flare, has both near 0."""

    offset: np.ndarray
    residual: np.ndarray


def grey_ramp(camera_rgb, reference_lab=COLORCHECKER24_LAB_D50):
    """`GreyRamp` of the neutral patches (`NEUTRAL_PATCHES`) of linear camera colours (24, 3)."""
    rgb = np.asarray(camera_rgb, dtype=np.float64)[NEUTRAL_PATCHES]
    y = _colour().Lab_to_XYZ(np.asarray(reference_lab, dtype=np.float64)[NEUTRAL_PATCHES], _spaces().d50)[:, 1]
    design = np.stack([y, np.ones_like(y)], axis=1)
    (gain, offset), *_ = np.linalg.lstsq(design, rgb, rcond=None)
    return GreyRamp(offset / rgb[0], (rgb - design @ np.stack([gain, offset])) / rgb)


def _design(rgb, model):
    """The terms (..., k) of linear colours (..., 3) that a `model` matrix (3, k) multiplies."""
    rgb = np.asarray(rgb, dtype=np.float64)
    if model == "linear":
        return rgb
    if model == "affine":
        return np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,))], axis=-1)
    return _colour().characterisation.polynomial_expansion_Finlayson2015(rgb, 2, root_polynomial_expansion=True)


def apply_color_matrix(matrix, rgb):
    """Apply a colour matrix (3, 3), (3, 4) or (3, 6) (see `COLOR_MODELS`) to linear colours (..., 3)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    model = next((m for m, shape in COLOR_MODELS.items() if shape == matrix.shape), None)
    if model is None:
        raise ValueError(f"apply_color_matrix: a colour matrix is 3x3, 3x4 or 3x6, got {matrix.shape}")
    return _design(rgb, model) @ matrix.T


@dataclass(frozen=True)
class ColorFit:
    """A fitted colour correction: matrix (3, k) of `model`, delta_e (n,) CIEDE2000 per patch (in-sample)."""

    model: str
    matrix: np.ndarray
    delta_e: np.ndarray

    @property
    def delta_e_mean(self):
        return float(np.mean(self.delta_e))


def _check_model(model):
    if model not in COLOR_MODELS:
        raise InputError(f"unknown colour model '{model}'; one of {', '.join(COLOR_MODELS)}")


def fit_color_matrix(camera_rgb, reference_lab=COLORCHECKER24_LAB_D50, model=DEFAULT_COLOR_MODEL, weights=None):
    """Colour matrix from linear camera colours (n, 3) to linear Rec.709, minimizing mean CIEDE2000.

    Starts from the linear least-squares fit to the references' linear Rec.709
    values and minimizes the (weighted) mean Delta E 2000 in CIELAB D50, the
    figure it is judged by (BFGS; the gradient by forward differences, all
    entries in one vectorized evaluation). Predictions are not clipped: the
    chart's cyan lies outside the Rec.709 gamut (its red is negative), and
    linear data may carry that. The model's terms are scaled to unit mean
    magnitude first so all entries have similar size. `weights` (n,) >= 0 (0
    drops a patch, e.g. a clipped one). Returns a `ColorFit` with Delta E for all patches.
    """
    _check_model(model)
    src = np.asarray(camera_rgb, dtype=np.float64)
    ref = np.asarray(reference_lab, dtype=np.float64)
    if src.shape != ref.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"fit_color_matrix: camera colours {src.shape} and references {ref.shape} must be (n, 3)")
    if not np.all(np.isfinite(src)):
        raise DataError("patch colours contain NaN or infinity")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    shape = COLOR_MODELS[model]
    if np.count_nonzero(w) < shape[1]:
        raise DataError(f"too few usable colour patches to fit a {model} colour matrix (at least {shape[1]})")
    design = _design(src, model)
    scale = np.abs(design[w > 0]).mean(axis=0)
    if not np.all(scale > 0):
        raise DataError("a colour channel is zero on every patch; the chart photo is unusable")
    scaled = design / scale
    sw = np.sqrt(w)[:, None]
    start = np.linalg.lstsq(scaled * sw, lab_d50_to_rec709(ref) * sw, rcond=None)[0].T

    colour, spaces = _colour(), _spaces()

    def losses(xs):
        """Weighted mean Delta E (k,) of k candidate scaled matrices (k, 3 * k_terms)."""
        pred = np.einsum("nj,kij->kni", scaled, xs.reshape(-1, *shape))
        de = delta_e_2000(colour.XYZ_to_Lab(pred @ spaces.rec709_to_xyz_d50.T, spaces.d50), ref)
        return de @ w / w.sum()

    def loss_and_gradient(x):
        step = _FIT_STEP * np.maximum(1.0, np.abs(x))
        values = losses(np.vstack([x, x + np.diag(step)]))
        return values[0], (values[1:] - values[0]) / step

    best = minimize(
        loss_and_gradient, start.ravel(), jac=True, method="BFGS", options={"gtol": _FIT_GTOL, "maxiter": _FIT_MAXITER}
    )
    x = best.x if best.fun < losses(start.ravel()[None])[0] else start.ravel()
    matrix = x.reshape(shape) / scale
    return ColorFit(model, matrix, delta_e_2000(rec709_to_lab_d50(design @ matrix.T), ref))


def leave_one_out_delta_e(camera_rgb, reference_lab=COLORCHECKER24_LAB_D50, model=DEFAULT_COLOR_MODEL, weights=None):
    """Delta E 2000 (n,) of each patch predicted by a fit to the other usable patches (`fit_color_matrix`).

    The honest figure for a model with many parameters on 24 patches: no
    patch is judged by a fit that saw it, nor started from one (the mean
    Delta E has local minima, so a start from the all-patch fit would leak the
    held-out patch). Patches with weight 0 are never in a fit and get NaN.
    """
    w = np.ones(len(camera_rgb)) if weights is None else np.asarray(weights, dtype=np.float64)
    out = np.full(len(camera_rgb), np.nan)
    for i in np.flatnonzero(w > 0):
        held_out = w.copy()
        held_out[i] = 0.0
        fit = fit_color_matrix(camera_rgb, reference_lab, model, held_out)
        out[i] = fit.delta_e[i]
    return out


@dataclass(frozen=True)
class ColorCalibration:
    """Result of `calibrate_color`: the chosen fit, all fits by model, leave-one-out Delta E by model, patch data,
    the neutral patches' `GreyRamp`."""

    fit: ColorFit
    fits: dict = field(repr=False)
    delta_e_loo: dict = field(repr=False)
    camera_rgb: np.ndarray = field(repr=False)
    clipped: np.ndarray = field(repr=False)
    outlines: np.ndarray = field(repr=False)
    image_size: tuple
    grey: GreyRamp = field(repr=False)

    @property
    def warnings(self):
        """One-line warnings about the chart photo (an offset in the neutral patches)."""
        offset = self.grey.offset
        if np.max(np.abs(offset)) <= GREY_OFFSET_WARNING:
            return []
        rgb = "/".join(f"{100 * v:+.1f}" for v in offset)
        return [
            f"the grey patches are not neutral to the camera: an offset of R/G/B {rgb} % of the white patch "
            "(flare from bright surroundings, or a black level that does not match the sensor's), which no colour "
            "matrix removes; shade the lens and photograph the chart filling more of the frame"
        ]

    @property
    def delta_e_mean_leave_one_out_by_model(self):
        """{model: mean leave-one-patch-out Delta E 2000 over the unclipped patches}."""
        return {m: float(np.nanmean(de)) for m, de in self.delta_e_loo.items()}

    @property
    def delta_e_mean_leave_one_out(self):
        """Mean leave-one-patch-out Delta E 2000 of the chosen model."""
        return self.delta_e_mean_leave_one_out_by_model[self.fit.model]


def calibrate_color(linear, model=DEFAULT_COLOR_MODEL, saturated=None):
    """Find the chart in linear RGB (H, W, 3) and fit every colour model; `fit` is the one asked for.

    Patches with pixels in `saturated` (H, W) are left out of the fits (their
    in-sample Delta E is still reported; their leave-one-out figure is NaN).
    """
    _check_model(model)
    linear = np.asarray(linear, dtype=np.float32)
    if linear.ndim != 3 or linear.shape[2] != 3:
        raise DataError(f"colour calibration needs an RGB image, got shape {linear.shape}")
    outlines = find_colorchecker(linear)
    rgb, clipped = patch_colors(linear, outlines, saturated)
    weights = (~clipped).astype(np.float64)
    fits = {m: fit_color_matrix(rgb, model=m, weights=weights) for m in COLOR_MODELS}
    loo = {m: leave_one_out_delta_e(rgb, model=m, weights=weights) for m in COLOR_MODELS}
    size = (linear.shape[1], linear.shape[0])
    return ColorCalibration(fits[model], fits, loo, rgb, clipped, outlines, size, grey_ramp(rgb))
