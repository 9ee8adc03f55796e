"""Statistical Synthesis: Portilla-Simoncelli statistics of the sample's eigen-textures imposed on a result.

Portilla and Simoncelli (2000) describe a texture by statistics of a
complex steerable pyramid (`synthesis.steerable`). Here, per eigen-texture
channel, and starting from the Texture Optimization result rather than from
noise (the paper's use), each iteration imposes:

- cross-scale statistics: the correlation of every band's magnitude with
  its parent band's magnitude (upsampled), by a linear regression step;
- band marginals: the distribution of every band's magnitudes (which fixes
  their mean, variance, skewness and kurtosis), by histogram matching, the
  phases kept;
- autocorrelation: the central (2 A + 1)^2 autocorrelation of the coarsest
  low-pass band, by filtering its spectrum with the ratio of the sample's
  and the result's power spectra of that window (Bartlett-tapered, so both
  stay non-negative);
- pixel marginals of the reconstructed channel, by histogram matching.

Only the first `channels` eigen-textures (the most energy) are processed;
the rest are kept. Marginals are stored as QUANTILES quantiles, so sample
and result may differ in size.
"""

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from btfcore.progress import progress_bar
from synthesis.steerable import build, reconstruct

__all__ = ["PSParams", "SampleStatistics", "impose_statistics", "statistics_distance"]

QUANTILES = 512
#: Windowed power spectra are floored at this fraction of their peak before their ratio is taken.
SPECTRUM_FLOOR = 1e-3


@dataclass(frozen=True)
class PSParams:
    n_scales: int = 4
    n_orient: int = 4
    channels: int = 8
    iterations: int = 1
    autocorrelation_radius: int = 3


def _quantiles(values):
    """The QUANTILES quantiles (linear interpolation) of `values`, sorted first: numpy selecting 512 order
    statistics from unsorted values took 7 times a sort (27 against 4 ms at 512x512); the same values."""
    return np.quantile(np.sort(np.asarray(values, np.float64), axis=None), np.linspace(0, 1, QUANTILES))


def _match(values, quantiles):
    """Histogram matching: the i-th smallest value becomes the target quantile at (i + 0.5) / n."""
    flat = values.ravel()
    out = np.empty(flat.size)
    out[np.argsort(flat)] = np.interp((np.arange(flat.size) + 0.5) / flat.size, np.linspace(0, 1, QUANTILES), quantiles)
    return out.reshape(values.shape)


def _parent(pyr, s, k):
    """Magnitude of the parent band of (s, k), resized to band (s, k)'s shape."""
    parent = np.abs(pyr.bands[s + 1][k]).astype(np.float32)
    h, w = pyr.bands[s][k].shape
    return cv2.resize(parent, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float64)


def _autocorrelation(image, radius):
    x = image - image.mean()
    ac = np.fft.fftshift(np.fft.ifft2(np.abs(np.fft.fft2(x)) ** 2).real) / x.size
    cy, cx = ac.shape[0] // 2, ac.shape[1] // 2
    r = min(radius, (ac.shape[0] - 1) // 2, (ac.shape[1] - 1) // 2)
    return ac[cy - r : cy + r + 1, cx - r : cx + r + 1]


def _windowed_spectrum(ac, shape):
    """Power spectrum (H, W) of an autocorrelation window, Bartlett-tapered so that it stays >= 0,
    placed at the origin of an H x W grid; floored at SPECTRUM_FLOOR of its peak."""
    grid = np.zeros(shape)
    r = ac.shape[0] // 2
    taper = 1.0 - np.abs(np.arange(-r, r + 1)) / (r + 1.0)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            grid[dy % shape[0], dx % shape[1]] += ac[dy + r, dx + r] * taper[dy + r] * taper[dx + r]
    spectrum = np.fft.fft2(grid).real
    return np.maximum(spectrum, SPECTRUM_FLOOR * max(spectrum.max(), 1e-30))


class SampleStatistics:
    """The statistics of the first `params.channels` channels of a sample image (h, w, k)."""

    def __init__(self, sample, params=PSParams()):
        self.params = params
        # Scales stop while the sample's coarsest low-pass band still has 8 x 8 texels.
        self.n_scales = max(1, min(params.n_scales, int(np.log2(min(sample.shape[:2]))) - 3))
        self.channels = []
        for c in range(min(params.channels, sample.shape[2])):
            pyr = build(sample[..., c], self.n_scales, params.n_orient)
            bands = [[_quantiles(np.abs(b)) for b in scale] for scale in pyr.bands]
            rho = [
                [
                    float(np.corrcoef(np.abs(pyr.bands[s][k]).ravel(), _parent(pyr, s, k).ravel())[0, 1])
                    for k in range(params.n_orient)
                ]
                for s in range(self.n_scales - 1)
            ]
            self.channels.append(
                {
                    "pixels": _quantiles(sample[..., c]),
                    "bands": bands,
                    "parent_correlation": rho,
                    "lowpass_ac": _autocorrelation(pyr.lowpass, params.autocorrelation_radius),
                }
            )


def _impose_channel(image, st, n_scales, params):
    pyr = build(image, n_scales, params.n_orient)
    for s in range(n_scales):
        for k in range(params.n_orient):
            band = pyr.bands[s][k]
            mag = np.abs(band)
            if s < n_scales - 1:
                p = _parent(pyr, s, k)
                sp, sm = p.std(), mag.std()
                if sp > 0 and sm > 0:
                    cov = np.mean((mag - mag.mean()) * (p - p.mean()))
                    beta = (st["parent_correlation"][s][k] * sm * sp - cov) / sp**2
                    mag = np.maximum(mag + beta * (p - p.mean()), 0.0)
            phase = np.where(np.abs(band) > 0, band / np.maximum(np.abs(band), 1e-300), 1.0)
            pyr.bands[s][k] = _match(mag, st["bands"][s][k]) * phase
    low = pyr.lowpass
    target = _windowed_spectrum(st["lowpass_ac"], low.shape)
    current = _windowed_spectrum(_autocorrelation(low, params.autocorrelation_radius), low.shape)
    mean = low.mean()
    pyr.lowpass = np.fft.ifft2(np.fft.fft2(low - mean) * np.sqrt(target / current)).real + mean
    return _match(reconstruct(pyr), st["pixels"])


def impose_statistics(image, stats, progress=True):
    """Image (H, W, k) with the sample's statistics imposed on its first channels; float32."""
    out = np.array(image, np.float32, copy=True)
    n = len(stats.channels)

    def channel(c):
        out[..., c] = _impose_channel(out[..., c].astype(np.float64), stats.channels[c], stats.n_scales, stats.params)

    # Channels are independent and numpy's FFTs and sorts release the GIL: one thread per core.
    with ThreadPoolExecutor(max_workers=min(n, os.cpu_count() or 1) or 1) as pool:
        for _ in progress_bar(
            range(stats.params.iterations), desc="statistical synthesis", enabled=progress, unit="it"
        ):
            list(pool.map(channel, range(n)))
    return out


def statistics_distance(image, stats):
    """How far an image's statistics are from the sample's: mean relative error of band magnitude
    means and standard deviations and of pixel quantiles, over the processed channels."""
    errs = []
    for c, st in enumerate(stats.channels):
        pyr = build(image[..., c].astype(np.float64), stats.n_scales, stats.params.n_orient)
        for s, scale in enumerate(pyr.bands):
            for k, band in enumerate(scale):
                q = st["bands"][s][k]
                mag = np.abs(band)
                ref_mean, ref_std = q.mean(), q.std()
                cur = _quantiles(mag)
                errs.append(abs(cur.mean() - ref_mean) / max(ref_mean, 1e-12))
                errs.append(abs(cur.std() - ref_std) / max(ref_std, 1e-12))
        spread = max(st["pixels"][-1] - st["pixels"][0], 1e-12)
        errs.append(np.abs(_quantiles(image[..., c]) - st["pixels"]).mean() / spread)
    return float(np.mean(errs))
