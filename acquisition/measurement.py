"""The measurement format: a zarr group of linear radiance per (view, light, texel).

Layout (`format: btfdome.measurement`, `format_version: 1`, see docs/formats.md):

- `radiance`   float32 (n_views, n_lights, H, W, 3), linear, chunked per image tile
- `view_dirs`  float64 (n_views, 3), `light_dirs` float64 (n_lights, 3), unit vectors
- attributes: `size` [H, W], `texel_pitch_mm`, `color_space`, `provenance`

Nothing here loads the whole radiance array: reads are by image, texel,
region or tile; `to_dask` gives a lazy array for bigger computations.
"""

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from btfcore.errors import DataError, FormatError, InputError
from btfcore.storage import atomic_output

__all__ = [
    "MEASUREMENT_FORMAT",
    "MEASUREMENT_VERSION",
    "Region",
    "Measurement",
    "MeasurementWriter",
    "open_group_checked",
    "check_chunks_present",
    "EVERY_CHUNK_STORED",
    "STORE_EVERY_CHUNK",
    "check_radiance",
    "check_directions",
    "tiles",
]

MEASUREMENT_FORMAT = "btfdome.measurement"
MEASUREMENT_VERSION = 1
DEFAULT_TILE = 128
_UNIT_TOLERANCE = 1e-4


@dataclass(frozen=True)
class Region:
    """A rectangle of texels: column `x`, row `y`, width `w`, height `h`."""

    x: int
    y: int
    w: int
    h: int

    @classmethod
    def parse(cls, text):
        """Parse 'x,y,w,h'; raise `InputError` on bad text."""
        try:
            x, y, w, h = (int(v) for v in text.split(","))
        except ValueError:
            raise InputError(f"region '{text}' is not x,y,w,h in texels (e.g. 0,0,64,64)") from None
        return cls(x, y, w, h)

    @classmethod
    def full(cls, height, width):
        return cls(0, 0, width, height)

    def check_inside(self, height, width, what="the image"):
        """Raise `InputError` unless the region is non-empty and inside an H x W grid."""
        if self.w <= 0 or self.h <= 0:
            raise InputError(
                f"region x={self.x},y={self.y},w={self.w},h={self.h} is empty; width and height must be positive"
            )
        if self.x < 0 or self.y < 0 or self.x + self.w > width or self.y + self.h > height:
            raise InputError(
                f"region x={self.x},y={self.y},w={self.w},h={self.h} lies outside {what} "
                f"of {width}x{height} texels (W x H)"
            )
        return self

    @property
    def slices(self):
        """(row slice, column slice)."""
        return slice(self.y, self.y + self.h), slice(self.x, self.x + self.w)

    def as_list(self):
        return [self.x, self.y, self.w, self.h]


def tiles(region, tile):
    """Regions covering `region`, aligned to a grid of `tile` = (rows, cols) texels (or one int for both)."""
    th, tw = (tile, tile) if isinstance(tile, int) else tile
    for y0 in range(region.y - region.y % th, region.y + region.h, th):
        for x0 in range(region.x - region.x % tw, region.x + region.w, tw):
            y, x = max(y0, region.y), max(x0, region.x)
            y1 = min(y0 + th, region.y + region.h)
            x1 = min(x0 + tw, region.x + region.w)
            yield Region(x, y, x1 - x, y1 - y)


def check_radiance(values, where):
    """Raise `DataError` if radiance has NaN, infinities or negative values."""
    values = np.asarray(values)
    finite = np.isfinite(values)
    if not finite.all():
        raise DataError(f"{where}: {int((~finite).sum())} values are NaN or infinite; fix the source data")
    if (values < 0).any():
        raise DataError(
            f"{where}: {int((values < 0).sum())} values are negative (min {float(values.min()):.3g}); "
            "radiance must be >= 0 (subtract the black level before importing)"
        )


def check_directions(dirs, what, where):
    """`dirs` as an (n, 3) float64 array of unit vectors above the surface; `DataError` naming `where`
    (the file or store they come from) and `what` otherwise."""
    dirs = np.asarray(dirs, dtype=np.float64)
    if dirs.ndim != 2 or dirs.shape[1] != 3 or len(dirs) == 0:
        raise DataError(f"{where}: {what} must be a non-empty list of [x, y, z], got shape {dirs.shape}")
    if not np.isfinite(dirs).all():
        raise DataError(f"{where}: {what} contain NaN or infinite values")
    norms = np.linalg.norm(dirs, axis=1)
    if np.any(np.abs(norms - 1.0) > _UNIT_TOLERANCE):
        bad = int(np.argmax(np.abs(norms - 1.0)))
        raise DataError(f"{where}: {what}[{bad}] has length {norms[bad]:.6f}; directions must be unit vectors")
    if np.any(dirs[:, 2] < 0):
        bad = int(np.argmin(dirs[:, 2]))
        raise DataError(f"{where}: {what}[{bad}] points below the surface (z < 0)")
    return dirs


def open_group_checked(path, expected_format, known_version, what):
    """Open a zarr group read-only and check its `format` and `format_version` attributes."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception:
        raise FormatError(f"{path} is not a {what} (not a zarr group)") from None
    fmt = group.attrs.get("format")
    if fmt != expected_format:
        found = f"format '{fmt}'" if fmt else "no 'format' attribute"
        raise FormatError(f"{path} is not a {what} ({found}, expected '{expected_format}')")
    version = group.attrs.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise FormatError(f"{path}: {what} has an invalid format_version {version!r}")
    if version > known_version:
        raise FormatError(
            f"{path}: {what} format version {version} is newer than this btfdome reads "
            f"(up to {known_version}); upgrade btfdome"
        )
    return group


#: Group attribute of stores written with every chunk on disk (also chunks equal to the fill value), so
#: that a missing chunk means a damaged or incomplete copy rather than zeros.
EVERY_CHUNK_STORED = "every_chunk_stored"
#: zarr array configuration of such stores.
STORE_EVERY_CHUNK = {"write_empty_chunks": True}


def check_chunks_present(array, name, attrs, path):
    """Raise `FormatError` if a store that stores every chunk (`EVERY_CHUNK_STORED`) lacks some of `array`'s:
    zarr would read them as the fill value, i.e. silently as zeros. Counts the chunk files under
    PATH/NAME/c (zarr v3's default chunk keys): about 0.1 s per 10,000 chunks."""
    if not attrs.get(EVERY_CHUNK_STORED):
        return
    stored = sum(len(files) for _, _, files in os.walk(Path(path) / name / "c"))
    if stored < array.nchunks:
        raise FormatError(
            f"{path}: {array.nchunks - stored} of {array.nchunks} chunks of '{name}' are missing; "
            f"the store is damaged or an incomplete copy"
        )


class Measurement:
    """Read access to a measurement store; everything is read lazily from disk. `check_chunks`: verify at
    open that no chunk file is missing (`check_chunks_present`); off for what reads metadata only (`info`)
    and for tasks reopening a store their caller checked (compress's dask workers)."""

    def __init__(self, path, check_chunks=True):
        self.path = Path(path)
        group = open_group_checked(self.path, MEASUREMENT_FORMAT, MEASUREMENT_VERSION, "btfdome measurement")
        try:
            self.radiance = group["radiance"]
            self.view_dirs = check_directions(group["view_dirs"][:], "view_dirs", self.path)
            self.light_dirs = check_directions(group["light_dirs"][:], "light_dirs", self.path)
        except KeyError as e:
            raise FormatError(f"{self.path}: measurement is missing the array {e}") from None
        self.attrs = dict(group.attrs)
        if check_chunks:
            check_chunks_present(self.radiance, "radiance", self.attrs, self.path)
        shape = self.radiance.shape
        if len(shape) != 5 or shape[4] != 3 or shape[:2] != (len(self.view_dirs), len(self.light_dirs)):
            raise FormatError(
                f"{self.path}: radiance has shape {shape}, expected "
                f"({len(self.view_dirs)}, {len(self.light_dirs)}, H, W, 3) to match the directions"
            )

    n_views = property(lambda self: self.radiance.shape[0])
    n_lights = property(lambda self: self.radiance.shape[1])
    height = property(lambda self: self.radiance.shape[2])
    width = property(lambda self: self.radiance.shape[3])
    tile = property(lambda self: tuple(self.radiance.chunks[2:4]))
    texel_pitch_mm = property(lambda self: self.attrs.get("texel_pitch_mm"))
    color_space = property(lambda self: self.attrs.get("color_space"))
    provenance = property(lambda self: self.attrs.get("provenance", {}))

    @property
    def nbytes(self):
        """Size of the radiance array in memory, bytes."""
        return math.prod(self.radiance.shape) * self.radiance.dtype.itemsize

    def image(self, view, light):
        """Radiance image (H, W, 3) float32 for one (view, light) index pair."""
        return self.radiance[view, light]

    def abrdf(self, row, col):
        """Apparent BRDF of one texel: (n_views, n_lights, 3) float32."""
        return self.radiance[:, :, row, col]

    def read_region(self, region):
        """All directions for a region: (n_views, n_lights, h, w, 3) float32, read at once."""
        region.check_inside(self.height, self.width, f"the measurement {self.path.name}")
        rows, cols = region.slices
        return self.radiance[:, :, rows, cols]

    def tiles(self, region=None, tile=None):
        """Regions covering `region` (default: all) in chunk-aligned tiles."""
        region = region or Region.full(self.height, self.width)
        region.check_inside(self.height, self.width, f"the measurement {self.path.name}")
        return list(tiles(region, tile or self.tile))

    def to_dask(self):
        """The radiance as a lazy dask array with the store's chunks."""
        import dask.array as da

        return da.from_zarr(self.radiance)


class MeasurementWriter:
    """Create a measurement store, atomically: it appears under `path` only when complete.

    Use as a context manager; write every (view, light) image with
    `write_image` (or a whole view with `write_view`). Leaving the block with
    an error, or with images missing, leaves nothing under `path`.
    """

    def __init__(
        self,
        path,
        view_dirs,
        light_dirs,
        size,
        *,
        texel_pitch_mm=1.0,
        color_space="linear-rec709",
        provenance=None,
        tile=DEFAULT_TILE,
        overwrite=False,
    ):
        self.path = Path(path)
        self.view_dirs = check_directions(view_dirs, "view directions", self.path)
        self.light_dirs = check_directions(light_dirs, "light directions", self.path)
        height, width = (int(v) for v in size)
        if height <= 0 or width <= 0:
            raise InputError(f"{self.path}: measurement size must be positive, got {width}x{height}")
        if not (np.isfinite(texel_pitch_mm) and texel_pitch_mm > 0):
            raise InputError(f"{self.path}: texel pitch must be a positive number of mm, got {texel_pitch_mm}")
        self.shape = (len(self.view_dirs), len(self.light_dirs), height, width, 3)
        self._attrs = {
            "format": MEASUREMENT_FORMAT,
            "format_version": MEASUREMENT_VERSION,
            EVERY_CHUNK_STORED: True,
            "size": [height, width],
            "texel_pitch_mm": float(texel_pitch_mm),
            "color_space": color_space,
            "provenance": provenance or {},
        }
        self._tile = min(tile, height), min(tile, width)
        self._atomic = atomic_output(self.path, overwrite, remove_stale=True)
        self._written = None

    def __enter__(self):
        tmp = self._atomic.__enter__()
        group = zarr.open_group(str(tmp), mode="w", zarr_format=3)
        self.radiance = group.create_array(
            "radiance",
            shape=self.shape,
            dtype="float32",
            chunks=(1, 1) + self._tile + (3,),
            fill_value=0.0,
            config=STORE_EVERY_CHUNK,
        )
        group.create_array("view_dirs", data=self.view_dirs)
        group.create_array("light_dirs", data=self.light_dirs)
        self._group = group
        self._written = np.zeros(self.shape[:2], dtype=bool)
        self._covered = np.zeros(self.shape[0], dtype=np.int64)
        return self

    def write_image(self, view, light, image):
        """Store radiance (H, W, 3) for one (view, light); checked for NaN and negatives."""
        image = np.asarray(image, dtype=np.float32)
        if image.shape != self.shape[2:]:
            raise DataError(f"image for view {view}, light {light} has shape {image.shape}, expected {self.shape[2:]}")
        check_radiance(image, f"image for view {view}, light {light}")
        self.radiance[view, light] = image
        self._written[view, light] = True

    def write_view(self, view, images):
        """Store all lights of one view at once: (n_lights, H, W, 3)."""
        images = np.asarray(images, dtype=np.float32)
        if images.shape != self.shape[1:]:
            raise DataError(f"images for view {view} have shape {images.shape}, expected {self.shape[1:]}")
        check_radiance(images, f"images for view {view}")
        self.radiance[view] = images
        self._written[view, :] = True

    def write_block(self, view, region, images):
        """Store all lights of one view over a texel `region`: (n_lights, h, w, 3). A view counts as written
        once its regions (which must not overlap) cover the whole image."""
        images = np.asarray(images, dtype=np.float32)
        expected = (self.shape[1], region.h, region.w, 3)
        if images.shape != expected:
            raise DataError(
                f"block for view {view} at {region.as_list()} has shape {images.shape}, expected {expected}"
            )
        check_radiance(images, f"block for view {view} at {region.as_list()}")
        rows, cols = region.slices
        self.radiance[view, :, rows, cols] = images
        self._covered[view] += region.h * region.w
        self._written[view, :] = self._covered[view] >= self.shape[2] * self.shape[3]

    def __exit__(self, exc_type, exc, tb):
        if exc is None and not self._written.all():
            missing = np.argwhere(~self._written)
            v, l = missing[0]
            exc = DataError(f"{self.path}: {len(missing)} images were never written (first: view {v}, light {l})")
            self._atomic.__exit__(DataError, exc, None)
            raise exc
        if exc is None:
            self._group.attrs.update(self._attrs)
        return self._atomic.__exit__(exc_type, exc, tb)
