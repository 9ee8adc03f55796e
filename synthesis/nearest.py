"""Exact nearest-neighbour search over feature vectors (the E-step of Texture Optimization).

Squared distances |q|^2 - 2 q.c + |c|^2 in blocks of queries, one BLAS
product per block into a reused buffer, then an argmin: exact, and bounded
in memory by `block` x n_candidates floats.
"""

import numpy as np

__all__ = ["nearest_numpy", "nearest_reference"]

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


def nearest_reference(queries, candidates):
    """Plain reference: full distance matrix in float64."""
    d = ((np.asarray(queries, np.float64)[:, None, :] - np.asarray(candidates, np.float64)[None]) ** 2).sum(-1)
    best = np.argmin(d, axis=1)
    return best, d[np.arange(len(d)), best]
