"""A picture of the camera calibration's residuals, drawn with OpenCV (no plotting library).

Left: one bar per view, its RMS reprojection error (green used, red rejected),
with the overall RMS as a line. Right: every point's residual vector
(projected - detected) as a dot, magnified, same colours, with 0.5 px rings.
"""

import cv2
import numpy as np

from btfcore.images import write_png

__all__ = ["draw_residuals", "write_residuals_png"]

_BAR_PANEL_W, _SCATTER_W, _HEIGHT, _MARGIN = 640, 420, 420, 40
_GREEN, _RED, _GREY, _BLACK, _WHITE = (40, 160, 40), (210, 40, 40), (150, 150, 150), (0, 0, 0), (255, 255, 255)
#: Half-width of the scatter panel in pixels of residual.
_SCATTER_RANGE_PX = 1.5
#: Height of one warning line under the panels (px).
_WARNING_LINE_PX = 18


def _text(img, text, org, scale=0.45, color=_BLACK):
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def draw_residuals(calibration, warnings=()):
    """RGB uint8 image (420 + 18 per warning, 1060, 3) of a `CameraCalibration`'s residuals per view (labelled
    with the views' names) and per point; `warnings` (sentences) are written in red below."""
    img = np.full((_HEIGHT + _WARNING_LINE_PX * len(warnings), _BAR_PANEL_W + _SCATTER_W, 3), 255, np.uint8)
    rms = np.asarray(calibration.view_rms_px)
    n = len(rms)
    top = max(float(rms.max()) * 1.15, calibration.rms_px * 2, 0.1)
    x0, y0, y1 = _MARGIN + 10, _MARGIN, _HEIGHT - _MARGIN
    width = (_BAR_PANEL_W - x0 - 20) / max(n, 1)

    def y_of(v):
        return int(round(y1 - (y1 - y0) * v / top))

    cv2.line(img, (x0, y1), (_BAR_PANEL_W - 20, y1), _BLACK, 1)
    cv2.line(img, (x0, y0), (x0, y1), _BLACK, 1)
    for k in range(5):
        v = top * k / 4
        cv2.line(img, (x0 - 4, y_of(v)), (x0, y_of(v)), _BLACK, 1)
        _text(img, f"{v:.2f}", (2, y_of(v) + 4), 0.35)
    for i, (v, used) in enumerate(zip(rms, calibration.used)):
        left = int(x0 + i * width + 2)
        cv2.rectangle(img, (left, y_of(v)), (int(left + width - 4), y1), _GREEN if used else _RED, -1)
        if n <= 40:
            label = _fit_label(str(calibration.names[i]), int(width) - 2)
            _text(img, label, (left, y1 + 14), 0.3 if len(label) > 2 else 0.35)
    cv2.line(img, (x0, y_of(calibration.rms_px)), (_BAR_PANEL_W - 20, y_of(calibration.rms_px)), _GREY, 1)
    _text(
        img,
        f"RMS per view (px); overall {calibration.rms_px:.3f} px; "
        f"{int(np.sum(~np.asarray(calibration.used)))} rejected (red)",
        (x0, 22),
    )
    cx, cy, half = _BAR_PANEL_W + _SCATTER_W // 2, _HEIGHT // 2 + 10, _SCATTER_W // 2 - _MARGIN
    scale = half / _SCATTER_RANGE_PX
    for ring in np.arange(0.5, _SCATTER_RANGE_PX + 1e-9, 0.5):
        cv2.circle(img, (cx, cy), int(round(ring * scale)), _GREY, 1, cv2.LINE_AA)
    cv2.line(img, (cx - half, cy), (cx + half, cy), _GREY, 1)
    cv2.line(img, (cx, cy - half), (cx, cy + half), _GREY, 1)
    for name, used in zip(calibration.names, calibration.used):
        r = np.clip(calibration.residuals[name], -_SCATTER_RANGE_PX, _SCATTER_RANGE_PX)
        pts = np.round(np.stack([cx + r[:, 0] * scale, cy + r[:, 1] * scale], axis=1)).astype(int)
        for p in pts:
            cv2.circle(img, (int(p[0]), int(p[1])), 1, _GREEN if used else _RED, -1)
    _text(img, f"point residuals (px), rings every 0.5 px, clipped at {_SCATTER_RANGE_PX} px", (_BAR_PANEL_W + 10, 22))
    for i, warning in enumerate(warnings):
        _text(img, f"warning: {warning}", (10, _HEIGHT + _WARNING_LINE_PX * i + 4), 0.35, _RED)
    return img


def _fit_label(text, width_px):
    """`text` (a view's name, its suffix dropped) cut to what fits in `width_px` at the label size."""
    stem = text.rsplit(".", 1)[0] if "." in text else text
    chars = max(1, width_px // 6)
    return stem if len(stem) <= chars else stem[-chars:]


def write_residuals_png(path, calibration, warnings=()):
    """Draw `calibration`'s residuals (and `warnings`) and write them as a PNG at `path` (replacing an older one)."""
    write_png(path, draw_residuals(calibration, warnings), overwrite=True)
