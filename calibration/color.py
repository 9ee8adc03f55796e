"""Colour calibration: find the ColorChecker Classic 24, fit a colour-correction matrix, CIEDE2000.

The chart is found by `cv2.mcc` on an 8-bit tone-mapped copy; the patch
colours are taken from the LINEAR image inside the detected patch outlines.
A 3x3 (or 3x4 affine) matrix maps those linear camera colours to linear
Rec.709 / sRGB primaries (D65), fitted to minimize the mean CIEDE2000 to the
chart's published CIELAB D50 values. Colours are compared in CIELAB D50:
predictions go Rec.709 linear -> XYZ D65 -> Bradford -> XYZ D50 -> Lab.

Method and measured figures: docs/calibration.md.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import minimize

from btfcore.errors import DataError, InputError

__all__ = [
    "COLORCHECKER24_LAB_D50",
    "COLOR_MODELS",
    "ColorFit",
    "ColorCalibration",
    "delta_e_2000",
    "lab_to_xyz",
    "xyz_to_lab",
    "rec709_to_xyz_d65",
    "rec709_to_lab_d50",
    "lab_d50_to_rec709",
    "find_colorchecker",
    "patch_colors",
    "fit_color_matrix",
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

#: "linear": 3x3 matrix (keeps black at black and commutes with exposure); "affine": 3x4.
COLOR_MODELS = ("linear", "affine")

#: CIE white points (X, Y, Z), Y = 1.
_WHITE_D65 = np.array([0.95047, 1.0, 1.08883])
_WHITE_D50 = np.array([0.96422, 1.0, 0.82521])
#: Linear Rec.709 / sRGB -> XYZ (D65), IEC 61966-2-1.
_REC709_TO_XYZ = np.array(
    [[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750], [0.0193339, 0.1191920, 0.9503041]]
)
_BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])
_LAB_EPS, _LAB_KAPPA = 216.0 / 24389.0, 24389.0 / 27.0

#: Fraction (linear size) of each detected patch outline whose pixels are averaged: the
#: outlines reach the patch borders, where the black frame bleeds in.
PATCH_INNER_FRACTION = 0.6
#: Nelder-Mead polish: stopping tolerances (scaled matrix entries, mean Delta E) and iteration cap.
_FIT_XTOL, _FIT_FTOL, _FIT_MAXITER = 1e-8, 1e-8, 20000


def _adaptation(src_white, dst_white):
    lms_src, lms_dst = _BRADFORD @ src_white, _BRADFORD @ dst_white
    return np.linalg.inv(_BRADFORD) @ np.diag(lms_dst / lms_src) @ _BRADFORD


_D65_TO_D50 = _adaptation(_WHITE_D65, _WHITE_D50)


def rec709_to_xyz_d65(rgb):
    """Linear Rec.709 RGB (..., 3) -> CIE XYZ (..., 3) for a D65 white of Y = 1."""
    return np.asarray(rgb, dtype=np.float64) @ _REC709_TO_XYZ.T


def xyz_to_lab(xyz, white=_WHITE_D50):
    """CIE XYZ (..., 3) -> CIELAB (..., 3) relative to `white` (3,) (default D50)."""
    t = np.asarray(xyz, dtype=np.float64) / white
    f = np.where(t > _LAB_EPS, np.cbrt(t), (_LAB_KAPPA * t + 16.0) / 116.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])], -1)


def lab_to_xyz(lab, white=_WHITE_D50):
    """CIELAB (..., 3) -> CIE XYZ (..., 3) relative to `white` (default D50); inverse of `xyz_to_lab`."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16.0) / 116.0
    f = np.stack([fy + lab[..., 1] / 500.0, fy, fy - lab[..., 2] / 200.0], -1)
    t = np.where(f**3 > _LAB_EPS, f**3, (116.0 * f - 16.0) / _LAB_KAPPA)
    return t * white


def rec709_to_lab_d50(rgb):
    """Linear Rec.709 RGB (..., 3), white = 1 -> CIELAB D50 (..., 3) via Bradford adaptation."""
    return xyz_to_lab(rec709_to_xyz_d65(rgb) @ _D65_TO_D50.T)


def lab_d50_to_rec709(lab):
    """CIELAB D50 (..., 3) -> linear Rec.709 RGB (..., 3); inverse of `rec709_to_lab_d50`."""
    xyz65 = lab_to_xyz(lab) @ np.linalg.inv(_D65_TO_D50).T
    return xyz65 @ np.linalg.inv(_REC709_TO_XYZ).T


def delta_e_2000(lab1, lab2, kl=1.0, kc=1.0, kh=1.0):
    """CIEDE2000 colour difference between CIELAB arrays (..., 3), broadcast; returns (...).

    Implements Sharma, Wu and Dalal (2005), "The CIEDE2000 color-difference
    formula: implementation notes, supplementary test data, and mathematical
    observations", Color Res. Appl. 30(1), eqs. (1)-(17), including their notes
    on hue angles of achromatic colours and the mean hue across 0/360 degrees.
    NaN in, NaN out.
    """
    lab1, lab2 = np.asarray(lab1, dtype=np.float64), np.asarray(lab2, dtype=np.float64)
    l1, a1, b1 = lab1[..., 0], lab1[..., 1], lab1[..., 2]
    l2, a2, b2 = lab2[..., 0], lab2[..., 1], lab2[..., 2]
    c_mean = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2.0
    g = 0.5 * (1.0 - np.sqrt(c_mean**7 / (c_mean**7 + 25.0**7)))
    a1p, a2p = (1.0 + g) * a1, (1.0 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    # hue is 0 for achromatic colours (a' = b = 0), as eq. (4) prescribes
    h1p = np.where((a1p == 0) & (b1 == 0), 0.0, np.degrees(np.arctan2(b1, a1p)) % 360.0)
    h2p = np.where((a2p == 0) & (b2 == 0), 0.0, np.degrees(np.arctan2(b2, a2p)) % 360.0)
    dl, dc = l2 - l1, c2p - c1p
    dh = h2p - h1p
    dh = np.where(dh > 180.0, dh - 360.0, np.where(dh < -180.0, dh + 360.0, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    dhh = 2.0 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh) / 2.0)
    l_mean, cp_mean = (l1 + l2) / 2.0, (c1p + c2p) / 2.0
    hsum = h1p + h2p
    h_mean = np.where(
        np.abs(h1p - h2p) <= 180.0, hsum / 2.0, np.where(hsum < 360.0, (hsum + 360.0) / 2.0, (hsum - 360.0) / 2.0)
    )
    h_mean = np.where(c1p * c2p == 0, hsum, h_mean)
    t = (
        1.0
        - 0.17 * np.cos(np.radians(h_mean - 30.0))
        + 0.24 * np.cos(np.radians(2.0 * h_mean))
        + 0.32 * np.cos(np.radians(3.0 * h_mean + 6.0))
        - 0.20 * np.cos(np.radians(4.0 * h_mean - 63.0))
    )
    d_theta = 30.0 * np.exp(-(((h_mean - 275.0) / 25.0) ** 2))
    rc = 2.0 * np.sqrt(cp_mean**7 / (cp_mean**7 + 25.0**7))
    sl = 1.0 + 0.015 * (l_mean - 50.0) ** 2 / np.sqrt(20.0 + (l_mean - 50.0) ** 2)
    sc = 1.0 + 0.045 * cp_mean
    sh = 1.0 + 0.015 * cp_mean * t
    rt = -np.sin(np.radians(2.0 * d_theta)) * rc
    tl, tc, th = dl / (kl * sl), dc / (kc * sc), dhh / (kh * sh)
    return np.sqrt(tl**2 + tc**2 + th**2 + rt * tc * th)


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


def apply_color_matrix(matrix, rgb):
    """Apply a (3, 3) or (3, 4) colour matrix to linear colours (..., 3)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    rgb = np.asarray(rgb, dtype=np.float64)
    out = rgb @ matrix[:, :3].T
    return out + matrix[:, 3] if matrix.shape[1] == 4 else out


@dataclass(frozen=True)
class ColorFit:
    """A fitted colour matrix: matrix (3, 3) or (3, 4), delta_e (n,) CIEDE2000 per patch, model name."""

    model: str
    matrix: np.ndarray
    delta_e: np.ndarray

    @property
    def delta_e_mean(self):
        return float(np.mean(self.delta_e))


def fit_color_matrix(camera_rgb, reference_lab=COLORCHECKER24_LAB_D50, model="linear", weights=None):
    """Colour matrix from linear camera colours (n, 3) to linear Rec.709, minimizing mean CIEDE2000.

    Starts from the linear least-squares fit to the references' linear Rec.709
    values and minimizes the (weighted) mean Delta E 2000 in CIELAB D50, the
    figure it is judged by: BFGS, then a Nelder-Mead polish. Predictions are
    not clipped: the chart's cyan lies outside the Rec.709 gamut (its red is
    negative), and linear data may carry that. Columns are
    scaled to unit mean magnitude first so all entries have similar size. `weights` (n,) >= 0 (0 drops a patch,
    e.g. a clipped one). Returns a `ColorFit` with Delta E for all patches.
    """
    if model not in COLOR_MODELS:
        raise InputError(f"unknown colour model '{model}'; one of {', '.join(COLOR_MODELS)}")
    src = np.asarray(camera_rgb, dtype=np.float64)
    ref = np.asarray(reference_lab, dtype=np.float64)
    if src.shape != ref.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"fit_color_matrix: camera colours {src.shape} and references {ref.shape} must be (n, 3)")
    if not np.all(np.isfinite(src)):
        raise DataError("patch colours contain NaN or infinity")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    if np.count_nonzero(w) < (4 if model == "affine" else 3):
        raise DataError("too few usable colour patches to fit a colour matrix")
    design = np.hstack([src, np.ones((len(src), 1))]) if model == "affine" else src
    scale = np.abs(design[w > 0]).mean(axis=0)
    if not np.all(scale > 0):
        raise DataError("a colour channel is zero on every patch; the chart photo is unusable")
    scaled = design / scale
    target = lab_d50_to_rec709(ref)
    sw = np.sqrt(w)[:, None]
    start = np.linalg.lstsq(scaled * sw, target * sw, rcond=None)[0].T

    def loss(x):
        pred = scaled @ x.reshape(start.shape).T
        return float(np.sum(w * delta_e_2000(rec709_to_lab_d50(pred), ref)) / w.sum())

    best = minimize(loss, start.ravel(), method="BFGS")
    polished = minimize(
        loss,
        best.x,
        method="Nelder-Mead",
        options={"xatol": _FIT_XTOL, "fatol": _FIT_FTOL, "maxiter": _FIT_MAXITER, "adaptive": True},
    )
    x = min((start.ravel(), best.x, polished.x), key=loss)
    matrix = x.reshape(start.shape) / scale
    delta_e = delta_e_2000(rec709_to_lab_d50(design @ matrix.T), ref)
    return ColorFit(model, matrix, delta_e)


@dataclass(frozen=True)
class ColorCalibration:
    """Result of `calibrate_color`: the chosen fit, all fits by model, patch data, outlines."""

    fit: ColorFit
    fits: dict = field(repr=False)
    camera_rgb: np.ndarray = field(repr=False)
    clipped: np.ndarray = field(repr=False)
    outlines: np.ndarray = field(repr=False)
    image_size: tuple


def calibrate_color(linear, model="linear", saturated=None):
    """Find the chart in linear RGB (H, W, 3) and fit every colour model; `fit` is the one asked for.

    Patches with pixels in `saturated` (H, W) are left out of the fits (their Delta E is still reported).
    """
    linear = np.asarray(linear, dtype=np.float32)
    if linear.ndim != 3 or linear.shape[2] != 3:
        raise DataError(f"colour calibration needs an RGB image, got shape {linear.shape}")
    outlines = find_colorchecker(linear)
    rgb, clipped = patch_colors(linear, outlines, saturated)
    weights = (~clipped).astype(np.float64)
    fits = {m: fit_color_matrix(rgb, model=m, weights=weights) for m in COLOR_MODELS}
    return ColorCalibration(fits[model], fits, rgb, clipped, outlines, (linear.shape[1], linear.shape[0]))
