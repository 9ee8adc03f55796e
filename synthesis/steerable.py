"""A complex steerable pyramid in the frequency domain (Simoncelli and Freeman; Portilla and Simoncelli 2000).

Frequencies are normalized so that the Nyquist frequency along an axis is
1. A high-pass residual is split off first (raised-cosine transition in
log2 radius from -1 to 0), then each scale splits its low-pass image into
K oriented complex bands (radial transition -2 to -1, angular masks
2 a_K |cos(theta - pi k / K)|^(K-1) on one half-plane) and a low-pass part,
which is cropped to half size in the frequency domain (alias-free, since the
low-pass mask is zero beyond radius 1/2). The real parts of the bands carry
the two-sided filters a_K |cos|^(K-1) whose squares sum to 1 over k, so
`reconstruct` inverts `build` exactly (a tight frame). Band magnitudes are
the local amplitudes PS statistics use.
"""

from dataclasses import dataclass, field
from functools import lru_cache
from math import comb

import numpy as np

__all__ = ["Pyramid", "build", "reconstruct"]


@lru_cache(maxsize=64)
def _polar(shape):
    h, w = shape
    fy = (np.arange(h) - h // 2) / (h / 2)
    fx = (np.arange(w) - w // 2) / (w / 2)
    yy, xx = np.meshgrid(fy, fx, indexing="ij")
    r = np.hypot(xx, yy)
    r[h // 2, w // 2] = r[h // 2, w // 2 - 1] if w > 1 else 1.0
    log_r, theta = np.log2(r), np.arctan2(yy, xx)
    log_r.setflags(write=False)
    theta.setflags(write=False)
    return log_r, theta


def _transition(log_r, start):
    """(high, low) masks with high^2 + low^2 = 1, moving from low to high between log2 r = start and start + 1."""
    t = np.clip(log_r - start, 0.0, 1.0)
    return np.sin(0.5 * np.pi * t), np.cos(0.5 * np.pi * t)


@lru_cache(maxsize=256)
def _masks(shape, k, n_orient):
    """(high, low, two-sided, one-sided) masks of band k at a scale of this shape (cached: shapes repeat)."""
    log_r, theta = _polar(shape)
    hi, lo = _transition(log_r, -2.0)
    two, one = _angular(theta, k, n_orient)
    return hi, lo, two, one


def _angular(theta, k, n_orient):
    """Two-sided real mask a_K |cos(theta - theta_k)|^(K-1), and the one-sided complex mask (doubled)."""
    a = np.sqrt(2.0 ** (2 * (n_orient - 1)) / (n_orient * comb(2 * (n_orient - 1), n_orient - 1)))
    d = np.mod(theta - np.pi * k / n_orient + np.pi, 2 * np.pi) - np.pi
    two_sided = a * np.abs(np.cos(d)) ** (n_orient - 1)
    one_sided = np.where(np.abs(d) < np.pi / 2, 2.0 * two_sided, 0.0)
    return two_sided, one_sided


def _crop(spectrum):
    h, w = spectrum.shape
    h2, w2 = (h + 1) // 2, (w + 1) // 2
    y0, x0 = h // 2 - h2 // 2, w // 2 - w2 // 2
    return spectrum[y0 : y0 + h2, x0 : x0 + w2], (y0, x0)


def _embed(small, shape, offset):
    big = np.zeros(shape, complex)
    big[offset[0] : offset[0] + small.shape[0], offset[1] : offset[1] + small.shape[1]] = small
    return big


@dataclass
class Pyramid:
    """Bands of one image: `highpass` (H, W) real, `bands[s][k]` complex, `lowpass` real (coarsest)."""

    highpass: np.ndarray
    bands: list
    lowpass: np.ndarray
    n_orient: int
    shapes: list = field(repr=False)
    offsets: list = field(repr=False)


def _to_space(spectrum):
    return np.fft.ifft2(np.fft.ifftshift(spectrum))


def _to_freq(image):
    return np.fft.fftshift(np.fft.fft2(image))


def build(image, n_scales=4, n_orient=4):
    """Pyramid of a 2-D float image; sizes need not be powers of two."""
    image = np.asarray(image, np.float64)
    spectrum = _to_freq(image)
    log_r, _ = _polar(image.shape)
    hi0, lo0 = _transition(log_r, -1.0)
    highpass = _to_space(spectrum * hi0).real
    current = spectrum * lo0
    bands, shapes, offsets = [], [], []
    for _ in range(n_scales):
        scale = []
        for k in range(n_orient):
            hi, lo, _, one_sided = _masks(current.shape, k, n_orient)
            scale.append(_to_space(current * hi * one_sided))
        bands.append(scale)
        shapes.append(current.shape)
        current, offset = _crop(current * lo)
        offsets.append(offset)
    return Pyramid(highpass, bands, _to_space(current).real, n_orient, shapes, offsets)


def reconstruct(pyr):
    """The image (H, W) float64 whose pyramid is `pyr` (exact inverse of `build`)."""
    current = _to_freq(pyr.lowpass)
    for scale, shape, offset in zip(reversed(pyr.bands), reversed(pyr.shapes), reversed(pyr.offsets)):
        current = _embed(current, shape, offset) * _masks(shape, 0, pyr.n_orient)[1]
        for k, band in enumerate(scale):
            hi, _, two_sided, _ = _masks(shape, k, pyr.n_orient)
            current = current + _to_freq(band.real) * hi * two_sided
    log_r, _ = _polar(pyr.highpass.shape)
    hi0, lo0 = _transition(log_r, -1.0)
    return _to_space(current * lo0 + _to_freq(pyr.highpass) * hi0).real
