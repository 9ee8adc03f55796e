"""Rectify a photograph onto the sample's texel grid, with per-texel directions and validity.

Each texel is the average over s x s sub-texel samples, each interpolated
bilinearly in the (distorted) photograph, with s chosen from the photograph's
pixels per texel: when the photo has more pixels than texels, a texel is the
mean over the pixels it covers (area anti-aliasing), its sub-samples kept
`FOOTPRINT_INSET_PX` inside its edges so that neither the interpolation nor
the demosaicing mixes in the neighbouring texels; when it has fewer, it is a
bilinear interpolation. (OpenCV's remap quantizes sample positions to 1/32
pixel; `rectify_reference` interpolates exactly.) A texel is valid when every one of its samples lies
inside the photograph, in front of the camera, and on no invalid pixel
(saturated, masked).
"""

import threading
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from btfcore.errors import InputError

__all__ = [
    "Rectified",
    "rectify",
    "rectify_reference",
    "photo_window",
    "pixels_per_texel",
    "supersampling",
    "footprint_inset",
    "view_directions",
    "light_directions",
    "MAX_SUPERSAMPLE",
    "FOOTPRINT_INSET_PX",
]

#: Sub-texel samples per axis are capped (a texel of more than 16 x 16 pixels is still averaged on 16 x 16).
MAX_SUPERSAMPLE = 16
#: Bilinear interpolation reads pixels up to 1 px from a sample, and demosaicing spreads colour about as far,
#: so the sub-samples keep this far inside the texel's edges: the mean then sees the texel, not its
#: neighbours (docs/reprojection.md: assembly error 3.2% -> 2.4%, constraint photos 6.7% -> 5.6%).
FOOTPRINT_INSET_PX = 1.0
#: Sample maps kept per process (most recently used): an assembly rectifies every light of a camera in turn.
MAPS_CACHED = 4
#: ... but cover at least the central fifth of the texel (few pixels per texel).
MAX_INSET = 0.4


@dataclass(frozen=True)
class Rectified:
    """values float32 (rows, cols, C); valid bool (rows, cols)."""

    values: np.ndarray
    valid: np.ndarray


def pixels_per_texel(camera, grid):
    """The largest image-space length (pixels) of one texel edge anywhere on the grid."""
    corners = grid.points(1)[[0, 0, -1, -1], [0, -1, 0, -1]]
    pitch = grid.pitch_mm / 1000.0
    ends = camera.project(np.concatenate([corners, corners + [pitch, 0, 0], corners + [0, pitch, 0]]))
    base = ends[:4]
    return float(max(np.linalg.norm(ends[4:8] - base, axis=1).max(), np.linalg.norm(ends[8:] - base, axis=1).max()))


def supersampling(camera, grid):
    """Sub-texel samples per axis: about two per photo pixel a texel spans, at least 1."""
    return int(np.clip(np.ceil(pixels_per_texel(camera, grid)), 1, MAX_SUPERSAMPLE))


def footprint_inset(camera, grid, s):
    """How far (share of a texel edge) the sub-samples keep inside each side of the texel: `FOOTPRINT_INSET_PX`
    pixels, at most `MAX_INSET`; 0 without supersampling."""
    return 0.0 if s <= 1 else min(MAX_INSET, FOOTPRINT_INSET_PX / pixels_per_texel(camera, grid))


_maps_cache = OrderedDict()
_maps_lock = threading.Lock()


def _maps(camera, grid, s):
    """Sample positions uv (rows*s, cols*s, 2) float32 in photo pixels, `inside` (rows*s, cols*s) bool and
    the photo window (x0, y0, x1, y1) they read; read-only arrays, cached per camera (by value) and grid."""
    key = (camera.size, camera.K.tobytes(), camera.distortion.tobytes(), camera.R.tobytes(), camera.t.tobytes())
    inset = footprint_inset(camera, grid, s)
    key += (grid, s, inset)
    with _maps_lock:
        if key in _maps_cache:
            _maps_cache.move_to_end(key)
            return _maps_cache[key]
    points = grid.points(s, inset)
    uv = camera.project(points).astype(np.float32)
    in_front = camera.depth(points) > 0
    w, h = camera.size
    inside = in_front & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    # bilinear reads floor(u) and floor(u) + 1; remap's 1/32-pixel rounding can move either by one
    low = np.floor(uv.reshape(-1, 2).min(axis=0)) - 1
    high = np.floor(uv.reshape(-1, 2).max(axis=0)) + 3
    window = (
        int(np.clip(low[0], 0, w)),
        int(np.clip(low[1], 0, h)),
        int(np.clip(high[0], 1, w)),
        int(np.clip(high[1], 1, h)),
    )
    uv.flags.writeable = inside.flags.writeable = False
    with _maps_lock:
        _maps_cache[key] = uv, inside, window
        while len(_maps_cache) > MAPS_CACHED:
            _maps_cache.popitem(last=False)
    return uv, inside, window


def photo_window(camera, grid, supersample=None):
    """(x0, y0, x1, y1): the pixels x0 <= x < x1, y0 <= y < y1 of the photo that `rectify` reads for `grid`.
    A photo cropped to it and passed with `window=` rectifies to the same texels as the whole photo."""
    s = supersampling(camera, grid) if supersample is None else int(supersample)
    return _maps(camera, grid, s)[2]


def _box(values, s):
    """Mean over s x s blocks of (rows*s, cols*s, ...)."""
    if s == 1:
        return values
    r, c = values.shape[0] // s, values.shape[1] // s
    return values.reshape(r, s, c, s, *values.shape[2:]).mean(axis=(1, 3))


def _check_image(image, camera, invalid, window=None):
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        image = image[..., None]
    expected = camera.size if window is None else (window[2] - window[0], window[3] - window[1])
    if image.ndim != 3 or (image.shape[1], image.shape[0]) != expected:
        raise InputError(
            f"photo of {image.shape[1::-1] if image.ndim >= 2 else image.shape} pixels does not match "
            + (
                f"the calibrated camera's {camera.size[0]}x{camera.size[1]}"
                if window is None
                else f"its window {expected[0]}x{expected[1]} at ({window[0]}, {window[1]})"
            )
        )
    if invalid is None:
        invalid = np.zeros(image.shape[:2], bool)
    invalid = np.asarray(invalid, bool)
    if invalid.shape != image.shape[:2]:
        raise InputError(f"invalid-pixel mask {invalid.shape} does not match the photo {image.shape[:2]}")
    return image, invalid


def rectify(image, camera, grid, *, invalid=None, supersample=None, window=None):
    """Map a photo (H, W[, C]) taken by `camera` onto `grid`; `invalid` (H, W) marks unusable pixels.

    `window`: `image` (and `invalid`) are the crop of the photo at `photo_window(camera, grid, supersample)`
    (the same texels, from a seventh of a dome photo's pixels).
    """
    s = supersampling(camera, grid) if supersample is None else int(supersample)
    uv, inside, own = _maps(camera, grid, s)
    if window is not None and tuple(window) != own:
        raise ValueError(f"window {tuple(window)} is not the rectification's {own}")
    image, invalid = _check_image(image, camera, invalid, window)
    if window is not None:
        uv = uv - np.array(window[:2], np.float32)
    channels = [
        cv2.remap(image[..., c], uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        for c in range(image.shape[2])
    ]
    samples = np.stack(channels, axis=-1)
    bad = (
        cv2.remap(invalid.astype(np.float32), uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        > 0
    )
    ok = inside & ~bad
    values = _box(samples, s).astype(np.float32)
    valid = _box(ok.astype(np.float32), s) == 1.0
    return Rectified(values, valid)


def rectify_reference(image, camera, grid, *, invalid=None, supersample=1):
    """Plain numpy version of `rectify` (own bilinear interpolation), the reference for tests."""
    image, invalid = _check_image(image, camera, invalid)
    s = int(supersample)
    uv, inside, _ = _maps(camera, grid, s)
    u = np.clip(uv[..., 0].astype(np.float64), 0, camera.size[0] - 1)
    v = np.clip(uv[..., 1].astype(np.float64), 0, camera.size[1] - 1)
    u0 = np.minimum(np.floor(u).astype(int), camera.size[0] - 2)
    v0 = np.minimum(np.floor(v).astype(int), camera.size[1] - 2)
    fu, fv = (u - u0)[..., None], (v - v0)[..., None]
    samples = (
        (1 - fu) * (1 - fv) * image[v0, u0]
        + fu * (1 - fv) * image[v0, u0 + 1]
        + (1 - fu) * fv * image[v0 + 1, u0]
        + fu * fv * image[v0 + 1, u0 + 1]
    )
    weights = ((1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv)
    neighbours = (invalid[v0, u0], invalid[v0, u0 + 1], invalid[v0 + 1, u0], invalid[v0 + 1, u0 + 1])
    bad = np.zeros(u.shape, bool)
    for weight, flag in zip(weights, neighbours):
        bad |= flag & (weight[..., 0] > 0)
    ok = inside & ~bad
    return Rectified(_box(samples, s).astype(np.float32), _box(ok.astype(np.float32), s) == 1.0)


def view_directions(camera, grid):
    """Unit vectors (rows, cols, 3) from each texel centre towards the camera centre."""
    d = camera.centre - grid.points(1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def light_directions(grid, *, direction=None, position_m=None):
    """Unit vectors (rows, cols, 3) towards a distant light `direction` (3,) or a point light at `position_m`."""
    if (direction is None) == (position_m is None):
        raise InputError("give exactly one of a light direction and a light position")
    if direction is not None:
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        return np.broadcast_to(d, grid.shape + (3,)).copy()
    d = np.asarray(position_m, dtype=np.float64) - grid.points(1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)
