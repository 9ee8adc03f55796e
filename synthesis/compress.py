"""Compression of a measurement into a compressed BTF: log range reduction and truncated SVD.

The data matrix has one row per (view, light, channel) and one column per
texel: L = log(A + eps) ~ U S V^T with k components (the paper's
representation). Two methods:

- `exact`: the whole matrix in memory, LAPACK SVD; the reference, for small data.
- `randomized`: Halko, Martinsson and Tropp's randomized range finder with
  power iterations, streaming over texel tiles so that memory is bounded by
  a few tiles whatever the measurement's size. Passes over the data:
  1 (range) + power iterations + 1 (projected Gram) + 1 (write SV).

The last pass also measures every texel's compression error (its ABRDF RMSE
against the data, Eq. 11 in linear radiance), stored with the BTF as
`compression_error`: the enlargement's self-estimate takes the sample's own
error from it.

Each pass maps a function over the tiles, on local threads or, given a
`distributed.Client`, as tasks on a dask cluster (`synthesis.distributed`);
per-tile results are summed in tile order either way.
"""

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
import scipy.linalg

from acquisition.measurement import Measurement, Region, check_radiance
from btfcore import __version__
from btfcore.errors import DataError, InputError
from btfcore.progress import progress_bar
from synthesis.btf import BTFWriter
from synthesis.distributed import ordered_map

log = logging.getLogger(__name__)

__all__ = [
    "compress",
    "factorize_channels",
    "log_matrix",
    "choose_eps",
    "exact_svd",
    "texel_errors",
    "METHODS",
    "EPS_RELATIVE",
]

METHODS = ("auto", "exact", "randomized")
#: eps of the range reduction, relative to the mean radiance of the measurement.
EPS_RELATIVE = 1e-3
#: Largest eps a user may give, in units of the automatic one (i.e. the data's mean radiance).
MAX_EPS_RELATIVE = 1.0 / EPS_RELATIVE
#: Images sampled to estimate the mean radiance for eps.
EPS_SAMPLE_IMAGES = 16
#: Largest matrix (bytes, float32) that `auto` compresses with the in-memory exact SVD.
EXACT_MAX_BYTES = 64 * 2**20
#: Memory for one tile's data matrix (bytes, float32); tiles shrink until they fit.
DEFAULT_BLOCK_BYTES = 128 * 2**20
DEFAULT_OVERSAMPLE = 16
DEFAULT_POWER_ITERATIONS = 2


def log_matrix(block, eps):
    """(n_views, n_lights, h, w, 3) radiance -> (n_views * n_lights * 3, h * w) float32 log values."""
    nv, nl, h, w, c = block.shape
    rows = np.ascontiguousarray(np.asarray(block, np.float32).transpose(0, 1, 4, 2, 3)).reshape(nv * nl * c, h * w)
    return np.log(rows + np.float32(eps))


def choose_eps(measurement, region):
    """EPS_RELATIVE times the mean radiance of a few evenly spread images of the region."""
    n = measurement.n_views * measurement.n_lights
    picks = np.unique(np.linspace(0, n - 1, min(n, EPS_SAMPLE_IMAGES)).round().astype(int))
    rows, cols = region.slices
    means = [
        float(measurement.radiance[i // measurement.n_lights, i % measurement.n_lights, rows, cols].mean())
        for i in picks
    ]
    mean = float(np.mean(means))
    if not np.isfinite(mean):
        raise DataError(f"{measurement.path}: radiance contains NaN or infinite values; fix the source data")
    if mean <= 0:
        raise DataError(f"{measurement.path}: the sampled images are all black; nothing to compress")
    return EPS_RELATIVE * mean


def exact_svd(L, k, done=lambda step: None):
    """Truncated SVD of an in-memory matrix: U (rows, k), S (k,), SV = S V^T (k, cols), float64.
    `done(step)` is called after each of its two steps ("Gram matrix", "eigenvectors"), for progress.

    From the Gram matrix of the shorter side (L L^T or L^T L, float64) and its k leading eigenvectors
    (LAPACK's subset driver): the k components numpy's full SVD gives (tested against it), without the
    other min(rows, cols) - k of them, which were most of its time (a 1875 x 4096 matrix, 64x64 texels at
    dome1-25: 106 s against 22 s on the loaded 2-core machine). Squaring halves the relative precision
    of a singular value only below sqrt(float64 eps) = 1.5e-8 of the largest, far under k = 64's."""
    A = np.asarray(L, np.float64)
    wide = A.shape[0] <= A.shape[1]
    G = A @ A.T if wide else A.T @ A
    done("Gram matrix")
    n = len(G)
    k = min(k, n)
    values, vectors = scipy.linalg.eigh(G, subset_by_index=(n - k, n - 1))
    done("eigenvectors")
    order = np.argsort(values)[::-1]
    S = np.sqrt(np.maximum(values[order], 0.0))
    vectors = vectors[:, order]
    if wide:
        return vectors, S, vectors.T @ A
    U = (A @ vectors) / np.where(S > 0, S, 1.0)
    return U, S, S[:, None] * vectors.T


def _tile_shape(n_rows, tile, block_bytes):
    """The store's (rows, cols) tile, halved until one tile's matrix fits in `block_bytes`."""
    th, tw = tile
    while max(th, tw) > 8 and n_rows * th * tw * 4 > block_bytes:
        th, tw = max(1, th // 2), max(1, tw // 2)
    return th, tw


def _log_tile(source, t, eps):
    """One tile's log data matrix (rows, h * w), checked for NaN and negative radiance."""
    data = source.read_region(t)
    check_radiance(data, f"{source.path} texels x={t.x}..{t.x + t.w - 1}, y={t.y}..{t.y + t.h - 1}")
    return log_matrix(data, eps)


def _remote_tile(opener, path, eps, fn, index, t, *shared):
    """Worker side of a pass: open the source by path, read one tile, apply fn.

    Opened per task rather than cached per worker: opening is a few
    milliseconds, and a cache would go stale when a file is rewritten.
    """
    return fn(index, _log_tile(opener(path), t, eps), *shared)


def _read(i, L):
    """The tile's log matrix itself (the exact method gathers them)."""
    return L


# The pass functions take L as (rows, h * w) or as a stack (channels, rows, h * w) of independent matrices.
def _t(a):
    """Transpose of the last two axes."""
    return np.swapaxes(a, -1, -2)


def _sketch(i, L, seed, width):
    """L @ Omega_i (rows, width), Omega_i Gaussian from (seed, tile index): the same on any worker."""
    omega = np.random.default_rng([seed, i]).standard_normal((L.shape[-1], width), dtype=np.float32)
    return (L @ omega).astype(np.float64)


def _power(i, L, q32):
    """L L^T Q (rows, width): this tile's share of a power iteration."""
    return (L @ (_t(L) @ q32)).astype(np.float64)


def _gram(i, L, q32):
    """B B^T (width, width) with B = Q^T L: this tile's share of the projected Gram matrix."""
    b = (_t(q32) @ L).astype(np.float64)
    return b @ _t(b)


def _project(i, L, u32):
    """U^T L (k, h * w): the tile's eigen-texture values."""
    return _t(u32) @ L


#: Bytes of float32 decoded at once when measuring the compression error (a few such buffers live at once).
ERROR_BLOCK_BYTES = 16 * 2**20


def texel_errors(L, u32, sv):
    """Per-texel ABRDF RMSE (h * w,) float32 in linear radiance of the compressed values exp(U SV) - eps
    against the data exp(L) - eps (L (rows, h * w) log values, U (rows, k), SV (k, h * w)): Eq. 11 before
    the mean over texels, the compression's own error at every direction. In column blocks: memory
    bounded by ERROR_BLOCK_BYTES."""
    n = L.shape[1]
    out = np.empty(n, np.float32)
    step = max(1, ERROR_BLOCK_BYTES // (4 * L.shape[0]))
    for s in range(0, n, step):
        d = np.exp(u32 @ np.asarray(sv[:, s : s + step], np.float32))
        d -= np.exp(L[:, s : s + step])
        out[s : s + step] = np.sqrt(np.mean(np.square(d, out=d), axis=0, dtype=np.float64))
    return out


def _project_with_error(i, L, u32):
    """The tile's eigen-texture values U^T L (k, h * w) and its per-texel compression error (h * w,)."""
    sv = _t(u32) @ L
    return sv, texel_errors(L, u32, sv)


class _TileStream:
    """Passes over the log data matrix, one texel tile at a time: on local threads or on a dask cluster."""

    def __init__(self, source, region, eps, tile, workers, progress, client=None, matrix=None):
        self.source, self.region, self.eps = source, region, eps
        self.tiles = source.tiles(region, tile)
        self.workers, self.progress, self.client = workers, progress, client
        # matrix(source, tile) -> the tile's data matrix; local threads only (workers open sources by path).
        self.matrix = matrix or (lambda source, t: _log_tile(source, t, eps))
        self.passes = 0

    def map(self, fn, desc, *shared):
        """Yield fn(index, L_tile, *shared) for every tile, in order."""
        self.passes += 1
        bar = dict(total=len(self.tiles), desc=desc, enabled=self.progress, unit="tile")
        if self.client is not None:
            # Workers get the source's class and absolute path, never its data (this side checked its chunks).
            opener = partial(Measurement, check_chunks=False) if type(self.source) is Measurement else type(self.source)
            path = str(Path(self.source.path).resolve())
            items = [(opener, path, self.eps, fn, i, t) for i, t in enumerate(self.tiles)]
            yield from progress_bar(ordered_map(self.client, _remote_tile, items, shared), **bar)
            return
        work = lambda it: fn(it[0], self.matrix(self.source, it[1]), *shared)
        with ThreadPoolExecutor(self.workers) as pool:
            yield from progress_bar(pool.map(work, enumerate(self.tiles)), **bar)


def _randomized_svd(stream, n_rows, k, oversample, power_iterations, seed):
    """U (rows, k) and S (k,) of the streamed matrix, float64."""
    width = min(k + oversample, n_rows)
    total = power_iterations + 2
    y = sum(stream.map(_sketch, f"compress: range 1/{total}", seed, width))
    q = np.linalg.qr(y)[0]
    for it in range(power_iterations):
        y = sum(stream.map(_power, f"compress: power {it + 2}/{total}", q.astype(np.float32)))
        q = np.linalg.qr(y)[0]
    g = sum(stream.map(_gram, f"compress: gram {total}/{total}", q.astype(np.float32)))
    lam, w = np.linalg.eigh(g)
    order = np.argsort(lam, axis=-1)[..., ::-1][..., :k]
    w = np.take_along_axis(w, order[..., None, :], axis=-1)
    return q @ w, np.sqrt(np.clip(np.take_along_axis(lam, order, axis=-1), 0.0, None))


def factorize_channels(
    source,
    transform,
    components,
    *,
    seed=0,
    oversample=DEFAULT_OVERSAMPLE,
    power_iterations=DEFAULT_POWER_ITERATIONS,
    block_bytes=DEFAULT_BLOCK_BYTES,
    workers=None,
    progress=True,
):
    """Truncated SVD of each channel of `transform(radiance)`, streamed over the source's texel tiles.

    `transform` maps one tile's radiance (n_views, n_lights, h, w, 3) to
    float32 values (channels, rows, h * w); each channel is factorized on its
    own by the randomized method of `compress` (local threads). Returns U
    (channels, rows, k) float32, S (channels, k) float64, the tiles, and a
    generator of (tile, U^T values (channels, k, h * w)) over them in order
    (one more pass, run when iterated).
    """
    rows, texels = source.n_views * source.n_lights, source.height * source.width
    if not 1 <= components <= min(rows, texels):
        raise InputError(
            f"--components {components} is not possible here: use 1 to {min(rows, texels)} "
            f"(rows {rows} = views x lights, texels {texels})"
        )
    tile = _tile_shape(3 * rows, source.tile, block_bytes)
    matrix = lambda src, t: transform(src.read_region(t))
    stream = _TileStream(source, None, None, tile, workers or min(2, os.cpu_count() or 1), progress, matrix=matrix)
    U, S = _randomized_svd(stream, rows, components, oversample, power_iterations, seed)
    U32 = U.astype(np.float32)
    return U32, S, stream.tiles, zip(stream.tiles, stream.map(_project, "refit: write", U32))


def compress(
    measurement,
    out,
    *,
    components=64,
    region=None,
    method="auto",
    eps=None,
    seed=0,
    oversample=DEFAULT_OVERSAMPLE,
    power_iterations=DEFAULT_POWER_ITERATIONS,
    block_bytes=DEFAULT_BLOCK_BYTES,
    workers=None,
    client=None,
    overwrite=False,
    progress=True,
):
    """Compress `measurement` (or a region of it) into a compressed BTF at `out`.

    `measurement` is anything with the reading API of `Measurement` (a
    measurement store, a decoded UBO2014 file). With a `distributed.Client`
    as `client`, every pass over the data runs as one task per tile on the
    cluster's workers (each reads its tile from the source's path); without
    one, on `workers` local threads. Both give the same numbers up to
    float32 round-off in the per-tile products.

    Returns a dict of figures: method, components, eps, singular_values,
    abrdf_rmse (the mean of the per-texel compression error, also in the
    provenance), passes, seconds, executor.
    """
    start = time.perf_counter()
    if method not in METHODS:
        raise InputError(f"unknown compression method '{method}'; choose one of {', '.join(METHODS)}")
    region = region or Region.full(measurement.height, measurement.width)
    region.check_inside(measurement.height, measurement.width, f"the measurement {measurement.path.name}")
    n_rows = measurement.n_views * measurement.n_lights * 3
    n_cols = region.w * region.h
    limit = min(n_rows, n_cols)
    if not 1 <= components <= limit:
        raise InputError(
            f"--components {components} is not possible here: use 1 to {limit} "
            f"(rows {n_rows} = views x lights x 3, texels {n_cols})"
        )
    auto_eps = choose_eps(measurement, region)
    if eps is None:
        eps = auto_eps
    elif not 0 < eps <= auto_eps * MAX_EPS_RELATIVE:
        raise InputError(
            f"--eps must be positive and at most {auto_eps * MAX_EPS_RELATIVE:.3g} (the mean radiance "
            f"of the data: above it log(value + eps) flattens the data), got {eps}"
        )
    if method == "auto":
        method = "exact" if n_rows * n_cols * 4 <= EXACT_MAX_BYTES else "randomized"
        log.info(
            "the %d x %d log matrix is %.0f MB in float32: %s SVD (exact up to %.0f MB)",
            n_rows,
            n_cols,
            n_rows * n_cols * 4 / 2**20,
            method,
            EXACT_MAX_BYTES / 2**20,
        )
    workers = workers or min(2, os.cpu_count() or 1)
    executor = f"local threads ({workers})" if client is None else f"dask.distributed ({client.scheduler.address})"
    tile = _tile_shape(n_rows, measurement.tile, block_bytes)
    stream = _TileStream(measurement, region, eps, tile, workers, progress, client)

    if method == "exact":
        L = np.empty((n_rows, region.h, region.w), np.float32)
        for t, block in zip(stream.tiles, stream.map(_read, "compress: read")):
            L[:, t.y - region.y : t.y - region.y + t.h, t.x - region.x : t.x - region.x + t.w] = block.reshape(
                n_rows, t.h, t.w
            )
        with progress_bar(total=3, desc="compress: exact SVD", enabled=progress, unit="step") as bar:

            def done(step):
                bar.update()
                bar.set_postfix_str(f"{step} done")

            U, S, SV = exact_svd(L.reshape(n_rows, n_cols), components, done)
            error = texel_errors(L.reshape(n_rows, n_cols), U.astype(np.float32), SV)
            done("texel errors")
        del L
    else:
        U, S = _randomized_svd(stream, n_rows, components, oversample, power_iterations, seed)

    U32 = U.astype(np.float32)
    log.info(
        "eps %.3g, %d components; singular values %.4g .. %.4g (the last %.2g of the first)",
        eps,
        components,
        S[0],
        S[-1],
        S[-1] / S[0] if S[0] > 0 else 0.0,
    )
    provenance = {
        "stage": "compress",
        "source": str(measurement.path),
        "source_provenance": measurement.provenance,
        "source_size": [measurement.height, measurement.width],
        "method": method,
        "components": components,
        "eps": eps,
        "seed": seed,
        "executor": executor,
        "btfdome_version": __version__,
    }
    with BTFWriter(
        out,
        U32.reshape(measurement.n_views, measurement.n_lights, 3, components),
        (region.h, region.w),
        measurement.view_dirs,
        measurement.light_dirs,
        eps,
        texel_pitch_mm=measurement.texel_pitch_mm,
        color_space=measurement.color_space,
        provenance=provenance,
        extra_attrs={"source_region": region.as_list()},
        tile=measurement.tile,
        overwrite=overwrite,
        compression_error=True,
    ) as writer:
        if method == "exact":
            writer.SV[:] = SV.reshape(components, region.h, region.w)
            writer.compression_error[:] = error.reshape(region.h, region.w)
            error_sum = float(error.sum(dtype=np.float64))
        else:
            error_sum = 0.0
            for t, (sv, err) in zip(stream.tiles, stream.map(_project_with_error, "compress: write", U32)):
                window = (slice(t.y - region.y, t.y - region.y + t.h), slice(t.x - region.x, t.x - region.x + t.w))
                writer.SV[(slice(None),) + window] = sv.reshape(components, t.h, t.w)
                writer.compression_error[window] = err.reshape(t.h, t.w)
                error_sum += float(err.sum(dtype=np.float64))
        provenance["abrdf_rmse"] = error_sum / n_cols  # the mean compression error (updated before it is written)
    return {
        "method": method,
        "components": components,
        "eps": eps,
        "singular_values": [float(s) for s in S],
        "abrdf_rmse": error_sum / n_cols,
        "passes": stream.passes,
        "seconds": time.perf_counter() - start,
        "executor": executor,
    }
