"""Baselines the enlargement is compared with (benchmarks/enlarge.py, the demo's report).

- `tile`: the sample repeated with mirroring, placed so that it lies at `sample_at`.
- `guided-nn`: every output texel takes the sample texel whose 3x3 neighbourhood
  of log constraint values is closest to the photographs' (exact search).
Both return eigen-textures (H, W, k) to write with the sample's U.
"""

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from synthesis.btf import BTFWriter, CompressedBTF
from synthesis.constraint_model import ConstraintModel
from synthesis.nearest import nearest_numpy

__all__ = ["tile", "guided_nn", "write_eigen_textures"]


def _mirror_index(n, period, offset):
    """Index into a sample of length `period` for output positions 0..n-1, mirrored, aligned at `offset`."""
    i = (np.arange(n) - offset) % (2 * period)
    return np.where(i < period, i, 2 * period - 1 - i)


def tile(z, size, sample_at):
    """Mirror-tiled eigen-textures (H, W, k) from the sample's z (h, w, k)."""
    h, w = z.shape[:2]
    rows = _mirror_index(size[0], h, sample_at[1])
    cols = _mirror_index(size[1], w, sample_at[0])
    return z[rows][:, cols]


def guided_nn(btf, cset, z):
    """Eigen-textures (H, W, k): per texel the sample texel with the nearest 3x3 constraint neighbourhood."""
    model = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, cset)
    h, w, k = z.shape
    c_sample = model.evaluate(z.reshape(-1, k)).reshape(h, w, model.m).astype(np.float32)
    targets, _ = model.targets(cset)
    pad = lambda a: np.pad(a, ((1, 1), (1, 1), (0, 0)), mode="reflect")
    cand = sliding_window_view(pad(c_sample), (3, 3), axis=(0, 1)).reshape(h * w, -1)
    H, W = targets.shape[:2]
    query = sliding_window_view(pad(targets), (3, 3), axis=(0, 1)).reshape(H * W, -1)
    idx, _ = nearest_numpy(query, cand)
    return z.reshape(-1, k)[idx].reshape(H, W, k)


def write_eigen_textures(path, sample, z, *, overwrite=False):
    """Write eigen-textures z (H, W, k) with the sample's U as a compressed BTF; returns it opened."""
    with BTFWriter(
        path, sample.U, z.shape[:2], sample.view_dirs, sample.light_dirs, sample.eps, overwrite=overwrite
    ) as w:
        w.SV[:] = np.ascontiguousarray(np.moveaxis(z, 2, 0))
    return CompressedBTF(path)
