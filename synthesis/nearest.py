"""Exact nearest-neighbour search over feature vectors (the E-step of Texture Optimization).

`nearest_numpy`: squared distances |q|^2 - 2 q.c + |c|^2 in blocks of
queries, one BLAS product per block into a reused buffer, then an argmin:
exact, and bounded in memory by `block` x n_candidates floats.

`nearest_kdtree`: the same answer from a k-d tree (scipy's cKDTree, exact
search, float64 distances). PCA-reduced patch vectors have a steeply falling
spectrum, so the tree prunes most candidates: 3 to 7 times faster than the
BLAS search on the enlargement's E-steps (docs/benchmarks.md). Both may
differ where two candidates are within float32 rounding of each other.
"""

import os

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest_numpy", "nearest_kdtree", "nearest_reference"]

#: Queries per block: the distance buffer holds block x n_candidates float32.
DEFAULT_BLOCK = 256


def nearest_numpy(queries, candidates, block=DEFAULT_BLOCK):
    """Index (n,) of the nearest candidate (M, d) to each query (n, d), and its squared distance (n,)."""
    q = np.ascontiguousarray(queries, np.float32)
    c = np.ascontiguousarray(candidates, np.float32)
    ct = np.ascontiguousarray(c.T)
    c_norm = np.einsum("md,md->m", c, c)
    idx = np.empty(len(q), np.int64)
    dist = np.empty(len(q), np.float32)
    buf = np.empty((min(block, len(q)), len(c)), np.float32)
    for start in range(0, len(q), block):
        qb = q[start : start + block]
        out = buf[: len(qb)]
        np.matmul(qb, ct, out=out)
        out *= -2.0
        out += c_norm
        best = np.argmin(out, axis=1)
        idx[start : start + len(qb)] = best
        dist[start : start + len(qb)] = out[np.arange(len(qb)), best] + np.einsum("nd,nd->n", qb, qb)
    return idx, np.maximum(dist, 0.0)


def nearest_kdtree(queries, candidates):
    """Index (n,) of the nearest candidate (M, d) to each query (n, d), and its squared distance (n,) float32;
    exact, by a k-d tree queried on all cores."""
    tree = cKDTree(np.asarray(candidates, np.float64))
    dist, idx = tree.query(np.asarray(queries, np.float64), k=1, workers=os.cpu_count() or 1)
    return idx.astype(np.int64), (dist**2).astype(np.float32)


def nearest_reference(queries, candidates):
    """Plain reference: full distance matrix in float64."""
    d = ((np.asarray(queries, np.float64)[:, None, :] - np.asarray(candidates, np.float64)[None]) ** 2).sum(-1)
    best = np.argmin(d, axis=1)
    return best, d[np.arange(len(d)), best]
