"""A compressed BTF made ready for the page: half-float U and SV, an SV pyramid, direction lookup tables.

The page reconstructs radiance(v, l, p) = exp(U[v, l] @ SV[:, p]) - eps in its fragment shader; this module
lays the arrays out as WebGL2 textures expect them (little-endian float16: U in RGBA texels of four
components, SV one texture-array layer of RGBA texels per four components, padded to a multiple of 4)
and describes them in a JSON header (`meta`). SV is read and its pyramid computed when the server starts
or an export is written; each level's half floats are made when the page first asks for it.

- Each component j is scaled so that max |SV_j| = 1 (and U[..., j] by the same factor, so U @ SV is
  unchanged): half floats then keep their 11 significant bits for every component.
- SV levels: level 0 is the full resolution, each next level the 2x2 mean of the previous one (a mean in
  the log domain, which is what a mipmap of the eigen-textures means), until the longer side is at most
  `LOD_MIN_SIDE`. The page draws from the coarsest level first, then from the level that matches the
  screen (docs/viewer.md); finer levels are converted and sent only when a view needs them.
- Direction lookup (one per sampling): the azimuthal-equidistant disk (radius theta / 90 degrees, the
  disk `btfcore.directions.Sampling.interpolation_weights` interpolates in) cut into `LOOKUP_SIZE` squared
  cells; each cell names the Delaunay triangle (three sample indices) or, outside the sampling's hull,
  the nearest hull edge (two indices) that holds its centre. The shader computes the barycentric or edge
  weights itself from the samples' disk positions, so the weights are exact, not cell-quantized.
"""

import functools
import json
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import Delaunay, QhullError

from btfcore.directions import Sampling, to_theta_phi
from btfcore.errors import InputError
from btfcore.progress import progress_bar
from synthesis.btf import CompressedBTF, open_source
from synthesis.render import auto_exposure

__all__ = [
    "LOOKUP_SIZE",
    "LOD_MIN_SIDE",
    "U_TEXTURE_WIDTH",
    "Deferred",
    "PreparedBTF",
    "prepare",
    "resolve",
    "direction_lookup",
]

#: Cells per side of each direction lookup table. A cell smaller than the sampling's triangles is all that
#: matters: where a direction lies outside its own cell's triangle, the shader tries the eight neighbouring
#: cells' triangles, and outside them all the hull edges.
LOOKUP_SIZE = 256
#: The coarsest SV level has at most this many texels along its longer side.
LOD_MIN_SIDE = 128
#: Width of the U texture in RGBA texels (WebGL2 guarantees at least 2048); each row holds whole
#: direction pairs of 3 * k / 4 texels (channel-major).
U_TEXTURE_WIDTH = 2048
#: Threads that read and decompress SV tiles.
_READ_THREADS = 4
#: Cell kinds in the lookup table's fourth channel.
CELL_TRIANGLE, CELL_EDGE = 0, 1


@dataclass
class PreparedBTF:
    """One BTF as served: `meta` (JSON-able dict) and the named binary files (bytes)."""

    name: str
    meta: dict
    files: dict = field(default_factory=dict)

    def meta_bytes(self):
        return json.dumps(self.meta).encode()


def direction_lookup(directions, size=LOOKUP_SIZE):
    """The lookup table of a sampling, uint16 (size, size, 4) = (i0, i1, i2, kind) per disk cell, and its
    samples, float32 (3, n, 4): row 0 their disk coordinates (x, y, 0, 0), row 1 their unit vectors
    (x, y, z, 0), row 2 (first `n_hull` columns) the hull edges (i0, i1, 0, 0); returns (table, samples,
    n_hull). Row r, column c of the table is the cell centred at x = -1 + (c + 0.5) * 2 / size,
    y = -1 + (r + 0.5) * 2 / size; kind CELL_TRIANGLE names the Delaunay triangle holding the centre,
    CELL_EDGE a centre outside the hull (the shader then looks for the nearest hull edge). The
    triangulation is the one `Sampling.interpolation_weights` uses: scipy's Delaunay of the same disk
    points (tests/viewer/test_data.py holds the two together).
    """
    s = Sampling.from_directions("lookup", directions)
    theta, phi = s.theta_phi
    disk = np.column_stack([theta / 90 * np.cos(np.radians(phi)), theta / 90 * np.sin(np.radians(phi))])
    samples = np.zeros((3, len(disk), 4), np.float32)
    samples[0, :, :2] = disk
    samples[1, :, :3] = s.directions
    table = np.zeros((size * size, 4), np.uint16)
    table[:, 3] = CELL_EDGE
    try:
        tri = Delaunay(disk) if len(disk) >= 3 else None
    except QhullError:  # collinear samplings have no triangles: the page then uses the nearest sample
        tri = None
    if tri is None:
        return table.reshape(size, size, 4), samples, 0
    centres = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(centres, centres)
    simplex = tri.find_simplex(np.column_stack([x.ravel(), y.ravel()]))
    inside = simplex >= 0
    table[inside, :3] = tri.simplices[simplex[inside]]
    table[inside, 3] = CELL_TRIANGLE
    hull = tri.convex_hull
    samples[2, : len(hull), :2] = hull
    return table.reshape(size, size, 4), samples, len(hull)


def _bytes(a, dtype):
    """The array's bytes as `dtype` (a flat uint8 memoryview, no further copy)."""
    return memoryview(np.ascontiguousarray(a, dtype).reshape(-1).view(np.uint8))


class Deferred:
    """Bytes made on first use, once, by `make()` (thread-safe): a fine SV level is converted only when the
    page asks for it, so the coarse levels are served while the finest is still float32. `len()` is known
    at once (for the page's progress bar and the meta)."""

    def __init__(self, make, size):
        self._make, self._size, self._data = make, size, None
        self._lock = threading.Lock()

    def __len__(self):
        return self._size

    def get(self):
        with self._lock:
            if self._make is not None:
                self._data = self._make()
                self._make = None
            return self._data


def resolve(data):
    """The bytes of a served file (a `Deferred` is made now)."""
    return data.get() if isinstance(data, Deferred) else data


def _interleaved_halves(sv, scale):
    """(k4, h, w) float32 and its (k4,) scales -> bytes of (k4 / 4, h, w, 4) little-endian half floats
    sv / scale (RGBA texels of four components), converted one plane at a time with OpenCV's vectorized
    float16 conversion (the same rounding as numpy's astype, ten times faster)."""
    k4, h, w = sv.shape
    out = np.empty((k4 // 4, h, w, 4), "<f2")
    for q in range(k4 // 4):
        planes = [cv2.multiply(sv[j], float(1 / scale[j]), dtype=cv2.CV_16F) for j in range(4 * q, 4 * q + 4)]
        cv2.merge(planes, dst=out[q])
    return _bytes(out, "<f2")


def _downsample(sv, pool=None):
    """2x2 mean of (k, h, w) float32 -> (k, ceil(h/2), ceil(w/2)); an odd last row/column is repeated.
    One plane at a time (on `pool`'s threads where given), so that each plane's four reads stay in cache."""
    k, h, w = sv.shape
    out = np.empty((k, (h + 1) // 2, (w + 1) // 2), np.float32)

    def one(j):
        plane = sv[j]
        if h % 2 or w % 2:
            plane = np.pad(plane, ((0, h % 2), (0, w % 2)), mode="edge")
        o = out[j]
        np.add(plane[0::2, 0::2], plane[1::2, 0::2], out=o)
        o += plane[0::2, 1::2]
        o += plane[1::2, 1::2]
        o *= 0.25

    list((pool.map if pool else map)(one, range(k)))
    return out


def _open(path):
    """The compressed BTF at `path`; a measurement is refused with the command that compresses it (a UBO2014
    file by `open_source`, with the command that imports it)."""
    source = open_source(path)
    if not isinstance(source, CompressedBTF):
        raise InputError(
            f"{path} is a measurement; the viewer shows compressed BTFs: "
            f"'btfdome compress {path} --out {path.stem}.btf' makes one"
        )
    return source


def prepare(path, progress=True):
    """Read the compressed BTF at `path` (a zarr group, see `synthesis.btf`) into a `PreparedBTF`. SV is read
    and its pyramid computed now (in float32); each level's half floats are made when first served
    (`Deferred`), coarsest first as the page asks, so the page draws before the full resolution is converted."""
    path = Path(path)
    btf = _open(path)
    nv, nl, _, k = btf.U.shape
    k4 = -(-k // 4) * 4
    h, w = btf.height, btf.width
    sv = np.zeros((k4, h, w), np.float32)

    def read(t):
        rows, cols = t.slices
        sv[:k, rows, cols] = np.asarray(btf.SV[:, rows, cols], np.float32)

    # Tiles are read and decompressed in parallel (disjoint parts of `sv`), the pyramid's planes alike.
    with ThreadPoolExecutor(_READ_THREADS) as pool:
        with progress_bar(total=len(btf.tiles()), desc=f"reading {path.name}", enabled=progress, unit="tile") as bar:
            for _ in pool.map(read, btf.tiles()):
                bar.update()
        pyramid = [sv]
        while max(pyramid[-1].shape[1:]) > LOD_MIN_SIDE:
            pyramid.append(_downsample(pyramid[-1], pool))
    # max |SV_j| per component without a temporary of SV's size; NaN and infinities show in it
    scale = np.maximum(np.max(sv.reshape(k4, -1), axis=1), -np.min(sv.reshape(k4, -1), axis=1))
    if not (np.isfinite(scale).all() and np.isfinite(btf.U).all()):
        raise InputError(f"{path}: U or SV holds NaN or infinite values; fix the BTF")
    scale[scale == 0] = 1.0
    u = np.zeros((nv, nl, 3, k4), np.float32)
    u[..., :k] = btf.U * scale[:k]
    # Whole pairs per texture row, so the shader finds a pair's row with one division, not one per fetch.
    pair_texels = 3 * k4 // 4
    if pair_texels > U_TEXTURE_WIDTH:
        raise InputError(f"{path}: k = {k} components are more than the viewer's {4 * U_TEXTURE_WIDTH // 3}")
    pairs_per_row = U_TEXTURE_WIDTH // pair_texels
    u_rows = -(-(nv * nl) // pairs_per_row)
    u_tex = np.zeros((u_rows * pairs_per_row, pair_texels * 4), np.float32)
    u_tex[: nv * nl] = u.reshape(nv * nl, -1)
    u_tex = u_tex.reshape(u_rows, pairs_per_row * pair_texels * 4)
    u_tex = np.pad(u_tex, ((0, 0), (0, (U_TEXTURE_WIDTH - pairs_per_row * pair_texels) * 4)))
    files = {"U.bin": _bytes(u_tex, "<f2")}
    levels = []
    for i, level in enumerate(pyramid):
        lh, lw = level.shape[1:]
        name = f"SV{i}.bin"
        files[name] = Deferred(functools.partial(_interleaved_halves, level, scale), level.size * 2)
        levels.append({"file": name, "width": lw, "height": lh, "bytes": level.size * 2})
    lookups = {}
    for which, dirs in (("views", btf.view_dirs), ("lights", btf.light_dirs)):
        table, samples, n_hull = direction_lookup(dirs)
        files[f"{which}_lookup.bin"] = _bytes(table, "<u2")
        files[f"{which}_samples.bin"] = _bytes(samples, "<f4")
        theta, phi = to_theta_phi(dirs)
        lookups[which] = {
            "count": len(dirs),
            "hull_edges": n_hull,
            "theta_phi": np.column_stack([theta, phi]).round(4).tolist(),
        }
    meta = {
        "name": path.name,
        "width": w,
        "height": h,
        "components": k,
        "layers": k4 // 4,
        "n_views": nv,
        "n_lights": nl,
        "eps": btf.eps,
        "u_width": U_TEXTURE_WIDTH,
        "u_height": u_rows,
        "u_pairs_per_row": pairs_per_row,
        "lookup_size": LOOKUP_SIZE,
        "levels": levels,
        "views": lookups["views"],
        "lights": lookups["lights"],
        "default_exposure": _default_exposure(btf, u, pyramid[-1] / scale[:, None, None]),
        "texel_pitch_mm": btf.texel_pitch_mm,
        "color_space": btf.color_space,
    }
    return PreparedBTF(path.name, meta, files)


def _default_exposure(btf, u, coarsest):
    """`synthesis.render.auto_exposure` at the view and light nearest the pole, on the coarsest SV level."""
    pole = np.array([0.0, 0.0, 1.0])
    v = Sampling.from_directions("views", btf.view_dirs).nearest(pole)
    li = Sampling.from_directions("lights", btf.light_dirs).nearest(pole)
    image = np.exp(np.einsum("ck,khw->hwc", u[v, li], coarsest)) - np.float32(btf.eps)
    return float(auto_exposure(image))
