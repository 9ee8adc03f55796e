"""Rendering a BTF (measurement or compressed) flat, or wrapped on a cylinder, under a distant light.

Directions between the sampled ones are interpolated: barycentric weights
over the view sampling times those over the light sampling, applied to the
linear radiance images (at most 3 x 3 images per pixel).
"""

import logging
from pathlib import Path

import numpy as np

from btfcore.directions import Sampling, to_theta_phi
from btfcore.errors import InputError
from btfcore.images import write_exr, write_png

__all__ = [
    "render_flat",
    "render_cylinder",
    "describe_directions",
    "tonemap",
    "auto_exposure",
    "save_render",
    "srgb_encode",
    "LUMA",
]

#: The auto exposure maps this percentile of the luminance to `_AUTO_WHITE`.
_AUTO_PERCENTILE = 99.0
_AUTO_WHITE = 0.9
#: Rec. 709 luminance weights of linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)

log = logging.getLogger(__name__)


def _angles(direction):
    theta, phi = to_theta_phi(np.asarray(direction, np.float64))
    return f"{float(theta):.1f},{float(phi):.1f}"


def _blend(what, direction, dirs):
    """How `direction` is made of the sampled `dirs`: one of them, or which ones with which weights."""
    indices, weights = Sampling.from_directions(f"{what}s", dirs).interpolation_weights(direction)
    used = [(int(i), float(w)) for i, w in zip(indices, weights) if w > 0]
    if len(used) == 1:
        return f"{what} {_angles(direction)}: the source's {what} {used[0][0]} ({_angles(dirs[used[0][0]])})"
    parts = ", ".join(f"{i} ({_angles(dirs[i])}) x {w:.3f}" for i, w in used)
    return f"{what} {_angles(direction)}: interpolated between the source's {what}s {parts}"


def describe_directions(source, view_dir, light_dir):
    """One line on how `render_flat(source, view_dir, light_dir)` makes its image: for the view and the light,
    the source's sampled direction it is, or those it interpolates between with their weights."""
    return f"{_blend('view', view_dir, source.view_dirs)}; {_blend('light', light_dir, source.light_dirs)}"


def render_flat(source, view_dir, light_dir):
    """Radiance (H, W, 3) float32 of the flat sample seen from `view_dir`, lit from `light_dir`."""
    vi, vw = Sampling.from_directions("views", source.view_dirs).interpolation_weights(view_dir)
    li, lw = Sampling.from_directions("lights", source.light_dirs).interpolation_weights(light_dir)
    out = np.zeros((source.height, source.width, 3), np.float32)
    for a, wa in zip(vi, vw):
        for b, wb in zip(li, lw):
            if wa * wb > 0:
                out += np.float32(wa * wb) * np.asarray(source.image(int(a), int(b)), np.float32)
    return out


def render_cylinder(source, view_dir, light_dir, height_px=None):
    """Radiance (P, P, 3) float32 of the sample wrapped on a vertical cylinder (axis = image y), seen from
    `view_dir` and lit from `light_dir` (world directions; +z towards the default viewer, +y up).

    The texture's width spans the half of the cylinder facing +z (orthographic view), its height the
    cylinder's height; each pixel uses the directions in its own surface frame (tangent along the texture
    columns, normal outwards), so the material is seen at every angle from 0 to 90 degrees across the
    cylinder. Pixels off the cylinder, or where the view is behind the surface, are black; the light
    below a pixel's horizon gives black.
    """
    P = int(height_px or source.height)
    view = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    light = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
    # Orthographic image plane perpendicular to `view`, +y up, the cylinder of radius 1 centred.
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, view)
    right /= np.linalg.norm(right)
    uu, yy = np.meshgrid((np.arange(P) + 0.5) / P * 2 - 1, 1 - (np.arange(P) + 0.5) / P * 2)
    origins = uu[..., None] * right + yy[..., None] * up + 3.0 * view
    d = -view
    a = d[0] ** 2 + d[2] ** 2
    b = 2 * (origins[..., 0] * d[0] + origins[..., 2] * d[2])
    c = origins[..., 0] ** 2 + origins[..., 2] ** 2 - 1.0
    disc = b * b - 4 * a * c
    hit = disc >= 0
    t = (-b - np.sqrt(np.where(hit, disc, 0))) / (2 * a)
    points = origins + t[..., None] * d
    angle = np.arctan2(points[..., 0], points[..., 2])  # 0 facing +z
    hit &= (np.abs(angle) <= np.pi / 2) & (np.abs(points[..., 1]) <= 1)
    normal = np.stack([np.sin(angle), np.zeros_like(angle), np.cos(angle)], axis=-1)
    tangent = np.stack([np.cos(angle), np.zeros_like(angle), -np.sin(angle)], axis=-1)
    frame = np.stack([tangent, np.broadcast_to(up, tangent.shape), normal], axis=-2)  # rows: local x, y, z
    local_view = np.einsum("...ij,j->...i", frame, view)
    local_light = np.einsum("...ij,j->...i", frame, light)
    hit &= (local_view[..., 2] > 0) & (local_light[..., 2] > 0)
    cols = np.clip(((angle / np.pi + 0.5) * source.width).astype(int), 0, source.width - 1)
    rows = np.clip(((1 - points[..., 1]) / 2 * source.height).astype(int), 0, source.height - 1)
    px = np.flatnonzero(hit)
    vi, vw = Sampling.from_directions("views", source.view_dirs).interpolation_weights(local_view.reshape(-1, 3)[px])
    li, lw = Sampling.from_directions("lights", source.light_dirs).interpolation_weights(local_light.reshape(-1, 3)[px])
    r, c = rows.ravel()[px], cols.ravel()[px]
    out = np.zeros((P * P, 3), np.float32)
    for a_slot in range(3):
        for b_slot in range(3):
            w = vw[:, a_slot] * lw[:, b_slot]
            pairs = np.unique(np.stack([vi[:, a_slot], li[:, b_slot]], 1)[w > 0], axis=0)
            for va, lb in pairs:
                sel = np.flatnonzero((vi[:, a_slot] == va) & (li[:, b_slot] == lb) & (w > 0))
                image = np.asarray(source.image(int(va), int(lb)), np.float32)
                out[px[sel]] += (w[sel, None] * image[r[sel], c[sel]]).astype(np.float32)
    return out.reshape(P, P, 3)


def srgb_encode(linear):
    """sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def _auto_exposure(image):
    """(exposure, level): the scale that maps `level`, the 99th percentile of the luminance, to 0.9 (1 when
    the level is 0)."""
    level = float(np.percentile(image @ LUMA, _AUTO_PERCENTILE))
    return (_AUTO_WHITE / level if level > 0 else 1.0), level


def auto_exposure(image):
    """Scale that maps the 99th percentile of the luminance to 0.9 (1 for a black image)."""
    return _auto_exposure(image)[0]


def tonemap(image, exposure=None):
    """Linear radiance (H, W, 3) -> 8-bit sRGB for display; `exposure` scales before encoding."""
    exposure = auto_exposure(image) if exposure is None else exposure
    return (srgb_encode(np.asarray(image, np.float32) * exposure) * 255.0 + 0.5).astype(np.uint8)


def save_render(path, image, exposure=None, overwrite=False):
    """Write a render: `.png` tone-mapped 8-bit sRGB, `.exr` linear float. Returns the exposure used."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        write_exr(path, image, overwrite=overwrite)
        return 1.0
    if suffix == ".png":
        if exposure is None:
            exposure, level = _auto_exposure(image)
            how = f"automatic: the luminance's {_AUTO_PERCENTILE:g}th percentile, {level:.4g}, to {_AUTO_WHITE:g}"
        else:
            how = "as given"
        clipped = float((np.asarray(image, np.float32) * exposure > 1.0).any(axis=-1).mean())
        log.info("exposure %.4g (%s): %.1f%% of the pixels clip at white", exposure, how, 100 * clipped)
        write_png(path, tonemap(image, exposure), overwrite=overwrite)
        return exposure
    raise InputError(f"{path}: unknown image type '{suffix}'; use .png (tone-mapped) or .exr (linear)")
