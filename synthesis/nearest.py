"""Exact nearest-neighbour search over feature vectors (the E-step of Texture Optimization).

`nearest_numpy` (the CPU default): squared distances in blocks of queries,
|c|^2 - 2 q.c from one BLAS product per block of [-2 q, 1] against
[c; |c|^2] into a reused buffer, then an argmin, |q|^2 added to the
minimum only: exact, and bounded in memory by `block` x n_candidates
floats per worker. The blocks are shared by one worker thread per core,
each with one BLAS thread: these thin products (inner dimension d + 1) gain
nothing from BLAS's own threads, and the argmin is one thread. Its cost
does not depend on the data. `k_nearest_numpy`: the same blocks with an
argpartition for the k nearest (the border's nearest-neighbour correction,
`synthesis.correction`).

`nearest_kdtree`: the same answer from a k-d tree (scipy's cKDTree, exact
search, float64 distances). Its cost grows with the distance from a query
to its nearest candidate: on Texture Optimization's real E-steps (patches
still far from every sample patch) it is 2 to 14 times slower than the
BLAS search at the levels' 8x8 passes and up to 1.7 times faster only in
the 4x4 and 2x2 refinements, where the output already copies the sample;
2.4 to 4 times slower over all E-steps (docs/benchmarks.md, "The search on
real E-steps"). Both may differ where two candidates are within float32
rounding of each other.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np
from threadpoolctl import threadpool_limits

__all__ = [
    "nearest_numpy",
    "k_nearest_numpy",
    "nearest_kdtree",
    "nearest_reference",
    "k_nearest_reference",
    "search_workers",
    "one_blas_thread",
]

#: Queries per block: the distance buffer holds block x n_candidates float32 (64 x 30,000: 7.7 MB, in
#: cache; 64 and 128 were fastest on the E-steps of docs/benchmarks.md, 256 is 25% slower).
DEFAULT_BLOCK = 64


_blas = {"lock": threading.Lock(), "searches": 0, "limit": None}


@contextmanager
def one_blas_thread():
    """BLAS at one thread while any search (or other work that runs beside another) runs. The limit is
    process-wide: work that runs at once (the held-out border beside the output, tiles as dask tasks) shares
    it, and the last to end lifts it (the first to end lifting it gave the others' search workers BLAS's
    own threads too: more threads than cores, measured 19-24 CPU s for one 512x512 run)."""
    with _blas["lock"]:
        if _blas["searches"] == 0:
            _blas["limit"] = threadpool_limits(1, user_api="blas")
        _blas["searches"] += 1
    try:
        yield
    finally:
        with _blas["lock"]:
            _blas["searches"] -= 1
            if _blas["searches"] == 0:
                _blas["limit"].restore_original_limits()


def search_workers():
    """Worker threads of `nearest_numpy`: the cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def nearest_numpy(queries, candidates, block=DEFAULT_BLOCK, workers=None):
    """Index (n,) of the nearest candidate (M, d) to each query (n, d), and its squared distance (n,) float32;
    on `workers` threads (default `search_workers()`), the same result for any number."""
    n = len(queries)
    idx = np.empty(n, np.int64)
    dist = np.empty(n, np.float32)

    def take(out, start):
        best = np.argmin(out, axis=1)
        idx[start : start + len(out)] = best
        dist[start : start + len(out)] = out[np.arange(len(out)), best]

    q = _blocked_distances(queries, candidates, block, workers, take)
    dist += np.einsum("nd,nd->n", q, q)
    return idx, np.maximum(dist, 0.0)


def k_nearest_numpy(queries, candidates, k, block=DEFAULT_BLOCK, workers=None):
    """Indices (n, k) of the k nearest candidates (M, d), M >= k, to each query (n, d), nearest first, and
    their squared distances (n, k) float32: `nearest_numpy`'s blocked products, an argpartition per block."""
    n = len(queries)
    if not 1 <= k <= len(candidates):
        raise ValueError(f"k = {k} nearest of {len(candidates)} candidates")
    idx = np.empty((n, k), np.int64)
    dist = np.empty((n, k), np.float32)

    def take(out, start):
        part = np.argpartition(out, k - 1, axis=1)[:, :k] if k < out.shape[1] else np.argsort(out, axis=1)
        d = np.take_along_axis(out, part, axis=1)
        order = np.argsort(d, axis=1, kind="stable")
        idx[start : start + len(out)] = np.take_along_axis(part, order, axis=1)
        dist[start : start + len(out)] = np.take_along_axis(d, order, axis=1)

    q = _blocked_distances(queries, candidates, block, workers, take)
    dist += np.einsum("nd,nd->n", q, q)[:, None]
    return idx, np.maximum(dist, 0.0)


def _blocked_distances(queries, candidates, block, workers, take):
    """Call take(out, start) with |c|^2 - 2 q.c (b, M) float32 for each block of b <= `block` queries from
    `start`, the blocks shared by `workers` threads (each with one BLAS thread); returns the queries as
    float32 (n, d) for the caller to add |q|^2."""
    q = np.ascontiguousarray(queries, np.float32)
    c = np.ascontiguousarray(candidates, np.float32)
    n, d = q.shape
    # one product per block gives |c|^2 - 2 q.c: no separate passes over the buffer to scale and shift it
    left = np.empty((n, d + 1), np.float32)
    np.multiply(q, -2.0, out=left[:, :d])
    left[:, d] = 1.0
    right = np.empty((d + 1, len(c)), np.float32)
    right[:d] = c.T
    right[d] = np.einsum("md,md->m", c, c)

    def search(starts):
        buf = np.empty((min(block, n), len(c)), np.float32)
        for start in starts:
            out = buf[: min(block, n - start)]
            np.matmul(left[start : start + block], right, out=out)
            take(out, start)

    starts = range(0, n, block)
    workers = min(len(starts), search_workers() if workers is None else workers)
    if workers <= 1:
        search(starts)
    else:
        runs = [starts[len(starts) * i // workers : len(starts) * (i + 1) // workers] for i in range(workers)]
        with one_blas_thread(), ThreadPoolExecutor(workers) as pool:
            list(pool.map(search, runs))
    return q


def nearest_kdtree(queries, candidates):
    """Index (n,) of the nearest candidate (M, d) to each query (n, d), and its squared distance (n,) float32;
    exact, by a k-d tree queried on all cores."""
    from scipy.spatial import cKDTree  # here, not at the top: scipy.spatial is a fifth of a second to import

    tree = cKDTree(np.asarray(candidates, np.float64))
    dist, idx = tree.query(np.asarray(queries, np.float64), k=1, workers=os.cpu_count() or 1)
    return idx.astype(np.int64), (dist**2).astype(np.float32)


def nearest_reference(queries, candidates):
    """Plain reference: full distance matrix in float64."""
    idx, dist = k_nearest_reference(queries, candidates, 1)
    return idx[:, 0], dist[:, 0]


def k_nearest_reference(queries, candidates, k):
    """Plain reference: the k nearest (n, k) by a stable sort of the full distance matrix in float64."""
    d = ((np.asarray(queries, np.float64)[:, None, :] - np.asarray(candidates, np.float64)[None]) ** 2).sum(-1)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return idx, np.take_along_axis(d, idx, axis=1)
