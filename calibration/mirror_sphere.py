"""Light directions from photos of a mirror sphere: the sphere's outline, the highlight, the reflection.

Frame: the camera frame with x to the right of the image, y up, z towards
the camera (so a light behind the camera has z > 0). Image coordinates are
(x = column, y = row) with (0, 0) the centre of the top-left pixel. The method
and the measured figures are in docs/calibration.md.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from btfcore.errors import DataError

__all__ = [
    "MASK_LEVEL",
    "Circle",
    "fit_sphere_mask",
    "sphere_normals",
    "highlight_position",
    "mirror_directions",
]

#: Mask values at or above this fraction of the mask's maximum are inside the sphere.
MASK_LEVEL = 0.5
#: The highlight is the connected blob around the brightest pixel above this fraction of it.
HIGHLIGHT_LEVEL = 0.5
#: Smoothing (Gaussian sigma, px) before locating the brightest pixel, so one hot pixel cannot win.
HIGHLIGHT_SMOOTH_PX = 1.0


@dataclass(frozen=True)
class Circle:
    """A sphere's outline in the image: centre (cx, cy) and radius r in pixels."""

    cx: float
    cy: float
    r: float


def fit_sphere_mask(mask):
    """Centre and radius of a sphere from its mask (H, W), binary or anti-aliased, any dtype.

    Uses the mask's zeroth and first moments with the mask values as area
    fractions, so an anti-aliased disc gives its centre and radius to a small
    fraction of a pixel. Raises `DataError` for an empty mask.
    """
    w = _mask_fraction(mask)
    # values near 0 are background noise in 8-bit masks; keep only a partial-coverage rim and the inside
    w = np.where(w >= 1.0 / 255.0, w, 0.0)
    area = w.sum()
    ys, xs = np.indices(w.shape)
    cx, cy = (w * xs).sum() / area, (w * ys).sum() / area
    if area < 10:
        raise DataError(f"the sphere mask covers {area:.0f} pixels; too small to fit a sphere")
    return Circle(float(cx), float(cy), float(np.sqrt(area / np.pi)))


def sphere_normals(circle, shape):
    """Unit normals (H, W, 3) of the visible hemisphere, orthographic view, and its mask (H, W) bool."""
    ys, xs = np.indices(shape, dtype=np.float64)
    nx, ny = (xs - circle.cx) / circle.r, -(ys - circle.cy) / circle.r
    nz2 = 1.0 - nx**2 - ny**2
    inside = nz2 > 0
    return np.stack([nx, ny, np.sqrt(np.clip(nz2, 0.0, 1.0))], axis=-1), inside


def highlight_position(image, mask):
    """Sub-pixel position (x, y) of the specular highlight on a mirror sphere.

    image : (H, W) or (H, W, 3) linear intensity; mask : (H, W) sphere mask.
    The blob of pixels above `HIGHLIGHT_LEVEL` of the (lightly smoothed)
    maximum that contains the maximum; its centroid weighted by the excess
    over that level, which also handles clipped highlights (a flat top).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3:
        img = img.mean(axis=2)
    inside = np.asarray(mask) if np.asarray(mask).dtype == bool else _mask_bool(mask)
    if img.shape != inside.shape:
        raise DataError(f"image size {img.shape[::-1]} differs from the sphere mask's {inside.shape[::-1]}")
    img = np.where(inside, img, 0.0)
    smooth = cv2.GaussianBlur(img, (0, 0), HIGHLIGHT_SMOOTH_PX)
    peak = np.unravel_index(np.argmax(smooth), smooth.shape)
    if not smooth[peak] > 0:
        raise DataError("no highlight on the sphere: the image is black inside the mask")
    level = HIGHLIGHT_LEVEL * img[inside].max()
    _, labels = cv2.connectedComponents((img > level).astype(np.uint8), connectivity=8)
    label = labels[peak] if labels[peak] else labels.flat[np.argmax(np.where(labels > 0, img, -1))]
    weight = np.where(labels == label, img - level, 0.0)
    ys, xs = np.indices(img.shape)
    return float((weight * xs).sum() / weight.sum()), float((weight * ys).sum() / weight.sum())


def _mask_fraction(mask):
    """The mask (H, W) as a fraction of its maximum (grey masks averaged over channels); DataError if empty."""
    m = np.asarray(mask, dtype=np.float64)
    if m.ndim == 3:
        m = m.mean(axis=2)
    top = m.max() if m.size else 0.0
    if not top > 0:
        raise DataError("the sphere mask is empty; it must be white where the sphere is")
    return m / top


def _mask_bool(mask):
    return _mask_fraction(mask) >= MASK_LEVEL


def _reflect(normals, views):
    """Mirror directions: the view vectors (n, 3) reflected about the normals (n, 3)."""
    return 2.0 * np.sum(normals * views, axis=-1, keepdims=True) * normals - views


def mirror_directions(highlights, circle, camera_matrix=None):
    """Light directions (n, 3), unit, from highlight positions (n, 2) on a mirror sphere.

    Orthographic (view vector (0, 0, 1) everywhere) unless `camera_matrix`
    (3, 3) is given: then the sphere's centre is placed on the ray through the
    outline's centre at the distance where its radius subtends `circle.r`,
    each highlight's ray is intersected with the sphere and the view vector
    points back along that ray. Distant lights are assumed in both cases.
    """
    h = np.atleast_2d(np.asarray(highlights, dtype=np.float64))
    if camera_matrix is None:
        nx, ny = (h[:, 0] - circle.cx) / circle.r, -(h[:, 1] - circle.cy) / circle.r
        n = np.stack([nx, ny, np.sqrt(np.clip(1.0 - nx**2 - ny**2, 0.0, 1.0))], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        views = np.broadcast_to([0.0, 0.0, 1.0], n.shape)
        return _reflect(n, views)
    k = np.asarray(camera_matrix, dtype=np.float64)
    fx, fy, px, py = k[0, 0], k[1, 1], k[0, 2], k[1, 2]

    def rays(x, y):
        d = np.stack([(x - px) / fx, -(y - py) / fy, -np.ones_like(x)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    # unit sphere radius; the distance follows from the apparent radius (half angle asin(1/D))
    half_angle = np.arctan(circle.r / np.sqrt(fx * fy))
    centre = rays(np.array(circle.cx), np.array(circle.cy)) / np.sin(half_angle)
    d = rays(h[:, 0], h[:, 1])
    b = d @ centre
    disc = np.clip(b**2 - (centre @ centre - 1.0), 0.0, None)
    points = (b - np.sqrt(disc))[:, None] * d
    n = points - centre
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = _reflect(n, -d)
    return out / np.linalg.norm(out, axis=1, keepdims=True)
