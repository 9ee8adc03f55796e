"""The compressed BTF format and a common reader for anything that holds a BTF.

Layout (`format: btfdome.btf`, `format_version: 1`, see docs/formats.md):

- `U`   float32 (n_views, n_lights, 3, k)  eigen-ABRDFs
- `SV`  float32 (k, H, W)                 eigen-textures (S V^T as an image)
- `view_dirs`, `light_dirs` float64 (n, 3)
- optional `compression_error` float32 (H, W): per-texel ABRDF RMSE (linear radiance) of the BTF against
  the measurement it was compressed from (`btfdome compress` writes it)
- attributes: `eps` of the log range reduction value' = log(value + eps),
  `size`, `texel_pitch_mm`, `color_space`, `provenance` (stages and parameters)

Radiance for (view v, light l) at texel p is exp(U[v, l] @ SV[:, p]) - eps.
"""

from pathlib import Path

import numpy as np
import zarr

from acquisition.measurement import (
    EVERY_CHUNK_STORED,
    MEASUREMENT_FORMAT,
    STORE_EVERY_CHUNK,
    Measurement,
    Region,
    check_chunks_present,
    open_group_checked,
    tiles,
)
from btfcore.errors import FormatError, InputError
from btfcore.storage import atomic_output

#: The first bytes of a UBO2014 (DFMF) file (`synthesis.ubo2014` reads and writes them).
UBO_SIGNATURE = b"!DFMF08FCR"

__all__ = [
    "BTF_FORMAT",
    "BTF_VERSION",
    "UBO_SIGNATURE",
    "is_ubo2014_file",
    "CompressedBTF",
    "BTFWriter",
    "open_source",
    "from_log",
]

BTF_FORMAT = "btfdome.btf"
BTF_VERSION = 1
DEFAULT_TILE = 128


def from_log(log_values, eps):
    """Undo the range reduction: exp(x) - eps, in float32."""
    return np.exp(log_values, dtype=np.float32) - np.float32(eps)


class CompressedBTF:
    """Read access to a compressed BTF store; U is small and held in memory, SV is read lazily.
    `check_chunks`: verify at open that no chunk file is missing, as `Measurement`."""

    def __init__(self, path, check_chunks=True):
        self.path = Path(path)
        if hint := _ubo2014_hint(self.path):
            raise FormatError(f"{self.path} is not a btfdome compressed BTF{hint}")
        group = open_group_checked(self.path, BTF_FORMAT, BTF_VERSION, "btfdome compressed BTF")
        try:
            self.U = np.asarray(group["U"][:], dtype=np.float32)
            self.SV = group["SV"]
            self.view_dirs = np.asarray(group["view_dirs"][:], np.float64)
            self.light_dirs = np.asarray(group["light_dirs"][:], np.float64)
        except KeyError as e:
            raise FormatError(f"{self.path}: compressed BTF is missing the array {e}") from None
        self.attrs = dict(group.attrs)
        eps = self.attrs.get("eps")
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not 0 < eps < np.inf:
            raise FormatError(
                f"{self.path}: compressed BTF has no valid 'eps' attribute (a positive number), found {eps!r}"
            )
        self.eps = float(eps)
        #: per-texel compression error (H, W) (zarr array) where `btfdome compress` measured it, else None
        self.compression_error = group["compression_error"] if "compression_error" in group else None
        stored = ("U", "SV") + (() if self.compression_error is None else ("compression_error",))
        for name in stored if check_chunks else ():
            check_chunks_present(group[name], name, self.attrs, self.path)
        nv, nl, c, k = self.U.shape
        if c != 3 or (nv, nl) != (len(self.view_dirs), len(self.light_dirs)) or self.SV.shape[0] != k:
            raise FormatError(
                f"{self.path}: inconsistent shapes U {self.U.shape}, SV {self.SV.shape}, "
                f"{len(self.view_dirs)} views, {len(self.light_dirs)} lights"
            )
        if self.compression_error is not None and self.compression_error.shape != self.SV.shape[1:]:
            raise FormatError(
                f"{self.path}: compression_error is {self.compression_error.shape}, not the texels' {self.SV.shape[1:]}"
            )

    n_views = property(lambda self: self.U.shape[0])
    n_lights = property(lambda self: self.U.shape[1])
    components = property(lambda self: self.U.shape[3])
    height = property(lambda self: self.SV.shape[1])
    width = property(lambda self: self.SV.shape[2])
    tile = property(lambda self: tuple(self.SV.chunks[1:3]))
    texel_pitch_mm = property(lambda self: self.attrs.get("texel_pitch_mm"))
    color_space = property(lambda self: self.attrs.get("color_space"))
    provenance = property(lambda self: self.attrs.get("provenance", {}))

    def image(self, view, light):
        """Radiance image (H, W, 3) float32 for one (view, light) index pair, built tile by tile."""
        out = np.empty((self.height, self.width, 3), np.float32)
        u = self.U[view, light]
        for t in self.tiles():
            rows, cols = t.slices
            z = np.asarray(self.SV[:, rows, cols], np.float32)
            out[rows, cols] = from_log(np.einsum("ck,khw->hwc", u, z), self.eps)
        return out

    def abrdf(self, row, col):
        """Apparent BRDF of one texel: (n_views, n_lights, 3) float32."""
        z = np.asarray(self.SV[:, row, col], np.float32)
        return from_log(self.U @ z, self.eps)

    def read_region(self, region):
        """All directions for a region: (n_views, n_lights, h, w, 3) float32."""
        region.check_inside(self.height, self.width, f"the BTF {self.path.name}")
        rows, cols = region.slices
        z = np.asarray(self.SV[:, rows, cols], np.float32).reshape(self.components, -1)
        flat = from_log(self.U.reshape(-1, self.components) @ z, self.eps)
        return flat.reshape(self.n_views, self.n_lights, 3, region.h, region.w).transpose(0, 1, 3, 4, 2)

    def tiles(self, region=None, tile=None):
        region = region or Region.full(self.height, self.width)
        region.check_inside(self.height, self.width, f"the BTF {self.path.name}")
        return list(tiles(region, tile or self.tile))


class BTFWriter:
    """Create a compressed BTF store atomically; SV may be written tile by tile.

    Use as a context manager: set `SV[:, rows, cols]` for every texel (and, with
    `compression_error`, `compression_error[rows, cols]`); the store appears
    under `path` only when the block ends without error.
    """

    def __init__(
        self,
        path,
        U,
        size,
        view_dirs,
        light_dirs,
        eps,
        *,
        texel_pitch_mm=None,
        color_space="linear-rec709",
        provenance=None,
        extra_attrs=None,
        tile=DEFAULT_TILE,
        overwrite=False,
        compression_error=False,
    ):
        self.path = Path(path)
        self._with_error = compression_error
        self.U = np.asarray(U, np.float32)
        if self.U.ndim != 4 or self.U.shape[2] != 3:
            raise ValueError(f"U must be (n_views, n_lights, 3, k), got {self.U.shape}")
        self.size = tuple(int(s) for s in size)
        self._attrs = {
            "format": BTF_FORMAT,
            "format_version": BTF_VERSION,
            EVERY_CHUNK_STORED: True,
            "eps": float(eps),
            "size": list(self.size),
            "components": int(self.U.shape[3]),
            "texel_pitch_mm": texel_pitch_mm,
            "color_space": color_space,
            "provenance": provenance or {},
            **(extra_attrs or {}),
        }
        self._dirs = np.asarray(view_dirs, np.float64), np.asarray(light_dirs, np.float64)
        th, tw = (tile, tile) if isinstance(tile, int) else tile
        self._tile = min(th, self.size[0]), min(tw, self.size[1])
        self._atomic = atomic_output(self.path, overwrite, remove_stale=True)

    def __enter__(self):
        tmp = self._atomic.__enter__()
        group = zarr.open_group(str(tmp), mode="w", zarr_format=3)
        group.create_array("U", data=self.U, config=STORE_EVERY_CHUNK)
        group.create_array("view_dirs", data=self._dirs[0])
        group.create_array("light_dirs", data=self._dirs[1])
        self.SV = group.create_array(
            "SV",
            shape=(self.U.shape[3],) + self.size,
            dtype="float32",
            chunks=(self.U.shape[3],) + self._tile,
            fill_value=0.0,
            config=STORE_EVERY_CHUNK,
        )
        self.compression_error = None
        if self._with_error:
            self.compression_error = group.create_array(
                "compression_error",
                shape=self.size,
                dtype="float32",
                chunks=self._tile,
                fill_value=np.nan,
                config=STORE_EVERY_CHUNK,
            )
        self._group = group
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc is None:
            self._group.attrs.update(self._attrs)
        return self._atomic.__exit__(exc_type, exc, tb)


def open_source(path, check_chunks=True):
    """Open a measurement or a compressed BTF by its `format` attribute (`check_chunks` as for `Measurement`)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    try:
        fmt = zarr.open_group(str(path), mode="r").attrs.get("format")
    except Exception:
        fmt = None
    if fmt == MEASUREMENT_FORMAT:
        return Measurement(path, check_chunks)
    if fmt == BTF_FORMAT:
        return CompressedBTF(path, check_chunks)
    raise FormatError(f"{path} is neither a btfdome measurement nor a compressed BTF{_ubo2014_hint(path)}")


def is_ubo2014_file(path):
    """Whether `path` is a file that begins with the UBO2014 DFMF signature."""
    try:
        with open(path, "rb") as f:
            return f.read(len(UBO_SIGNATURE)) == UBO_SIGNATURE
    except OSError:  # a folder, or not there: not a UBO2014 file
        return False


def _ubo2014_hint(path):
    """' (it is a UBO2014 file: ... converts it)' when `path` is one (`is_ubo2014_file`), else ''."""
    if is_ubo2014_file(path):
        return f" (it is a UBO2014 file: 'btfdome import {Path(path).name} --out NAME.btf' converts it)"
    return ""
