"""Test oracle: the hand-written colour code that `calibration.color` had before colour-science.

Plain numpy: CIELAB, Rec.709 -> XYZ, Bradford adaptation D65 -> D50,
CIEDE2000 (Sharma, Wu and Dalal 2005) and the 3x3 / 3x4 fit minimizing the
mean CIEDE2000 (BFGS, then a Nelder-Mead polish). `tests/calibration/test_color.py`
holds the colour-science versions to these on seeded inputs.
"""

import numpy as np
from scipy.optimize import minimize

#: CIE white points (X, Y, Z), Y = 1.
_WHITE_D65 = np.array([0.95047, 1.0, 1.08883])
_WHITE_D50 = np.array([0.96422, 1.0, 0.82521])
#: Linear Rec.709 / sRGB -> XYZ (D65), IEC 61966-2-1.
_REC709_TO_XYZ = np.array(
    [[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750], [0.0193339, 0.1191920, 0.9503041]]
)
_BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])
_LAB_EPS, _LAB_KAPPA = 216.0 / 24389.0, 24389.0 / 27.0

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


def fit_color_matrix(camera_rgb, reference_lab, model="linear", weights=None):
    """Colour matrix from linear camera colours (n, 3) to linear Rec.709, minimizing mean CIEDE2000.

    Starts from the linear least-squares fit to the references' linear Rec.709
    values and minimizes the (weighted) mean Delta E 2000 in CIELAB D50, the
    figure it is judged by: BFGS, then a Nelder-Mead polish. Predictions are
    not clipped: the chart's cyan lies outside the Rec.709 gamut (its red is
    negative), and linear data may carry that. Columns are
    scaled to unit mean magnitude first so all entries have similar size. `weights` (n,) >= 0 (0 drops a patch,
    e.g. a clipped one). Returns a `ColorFit` with Delta E for all patches.
    """
    src = np.asarray(camera_rgb, dtype=np.float64)
    ref = np.asarray(reference_lab, dtype=np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    design = np.hstack([src, np.ones((len(src), 1))]) if model == "affine" else src
    scale = np.abs(design[w > 0]).mean(axis=0)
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
    return matrix, delta_e
