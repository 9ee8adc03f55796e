"""Rendering a BTF (measurement or compressed) as a flat sample under a distant light.

Directions between the sampled ones are interpolated: barycentric weights
over the view sampling times those over the light sampling, applied to the
linear radiance images (at most 3 x 3 images per render).
"""

from pathlib import Path

import numpy as np

from acquisition.dome import Sampling
from acquisition.errors import InputError
from acquisition.images import write_exr, write_png

__all__ = ["render_flat", "tonemap", "auto_exposure", "save_render", "srgb_encode", "LUMA"]

#: The auto exposure maps this percentile of the luminance to `_AUTO_WHITE`.
_AUTO_PERCENTILE = 99.0
_AUTO_WHITE = 0.9
#: Rec. 709 luminance weights of linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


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


def srgb_encode(linear):
    """sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def auto_exposure(image):
    """Scale that maps the 99th percentile of the luminance to 0.9 (1 for a black image)."""
    level = float(np.percentile(image @ LUMA, _AUTO_PERCENTILE))
    return _AUTO_WHITE / level if level > 0 else 1.0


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
        exposure = auto_exposure(image) if exposure is None else exposure
        write_png(path, tonemap(image, exposure), overwrite=overwrite)
        return exposure
    raise InputError(f"{path}: unknown image type '{suffix}'; use .png (tone-mapped) or .exr (linear)")
