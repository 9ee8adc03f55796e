"""Compiled kernels (numba) of Texture Optimization; each has a numpy reference it is tested against.

`vote`: the M-step's weighted voting of `synthesis.texture_optimization`
(reference `vote_reference` there). One pass over the patches in raster
order, each patch's texels accumulated channel by channel: no gathers into
temporaries, the touched output rows stay in cache (4 to 5 times faster
than the numpy voting at 512x512, docs/benchmarks.md). Compiled on first
use and cached beside this file (numba's `cache=True`).
"""

import numpy as np
from numba import njit

__all__ = ["vote"]


@njit(cache=True, nogil=True, boundscheck=False)
def _vote_kernel(flat, w, src, dst, wts, W, patch, acc, wsum):
    C = flat.shape[1]
    for p in range(src.shape[0]):
        wp = wts[p]
        for dy in range(patch):
            s = src[p] + dy * w
            t = dst[p] + dy * W
            for dx in range(patch):
                for c in range(C):
                    acc[t + dx, c] += wp * flat[s + dx, c]
                wsum[t + dx] += wp


def vote(sample, cy, cx, gy, gx, weights, shape, patch):
    """Weighted mean of the sample (h, w, C) patches at (cy, cx) pasted at (gy, gx) into an output of `shape`
    (H, W): (H, W, C) float32 and the weight sum (H, W)."""
    H, W = shape
    h, w, C = sample.shape
    flat = np.ascontiguousarray(sample, np.float32).reshape(-1, C)
    acc = np.zeros((H * W, C), np.float32)
    wsum = np.zeros(H * W, np.float32)
    src = (np.asarray(cy, np.int64) * w + cx).astype(np.int64)
    dst = (np.asarray(gy, np.int64) * W + gx).astype(np.int64)
    _vote_kernel(flat, w, src, dst, np.asarray(weights, np.float32), W, patch, acc, wsum)
    acc /= np.maximum(wsum, 1e-12)[:, None]
    return acc.reshape(H, W, C), wsum.reshape(H, W)
