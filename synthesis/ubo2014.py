"""Bonn University's UBO2014 compressed BTF files (DFMF, signature `!DFMF08FCR`): read, import, export.

DFMF ("decorrelated full matrix factorization") stores a BTF as three
colour channels, each factorized on its own: channel c's value for
(view v, light l) at texel p is U_c[v * n_lights + l] . SxV_c[p], in half,
single or double floats; a colour model turns the three channel values
into RGB. The byte layout is in docs/formats.md ("UBO2014 / DFMF").

Mapping to our compressed BTF (exp(U[v, l] @ SV[:, p]) - eps, one SV shared
by the three channels):

- Colour model 12 (log RGB: RGB = exp(c) - eps) is our representation
  channel by channel, so import and export are exact up to the file's
  float precision. Export writes our U per channel and SV as every
  channel's SxV; import stacks the channels' factors into one basis (k =
  sum of the channels' k, U block-diagonal over channels), or keeps one
  shared basis when the three SxV are identical, as in our own exports.
  The Bonn readers fix eps at DRR_EPS (1e-5); we store our eps in the
  header's XML string and read it back, so readers that ignore it see our
  radiance plus (eps - 1e-5) (at most 0.1% of the mean radiance with the
  default eps; compress with --eps 1e-5 for none).
- Every other supported colour model is not a log of RGB, so no exact
  mapping exists: import decodes RGB tile by tile and re-fits it with our
  compression (streaming randomized SVD of log(RGB + eps)), which is as
  accurate as compressing a measurement at that k. Decoded RGB below 0
  (lossy factors) is clipped to 0.
"""

import logging
import math
import re
import struct
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from acquisition.measurement import Region, tiles
from btfcore import __version__
from btfcore.directions import to_theta_phi
from btfcore.errors import DataError, FormatError, InputError
from btfcore.progress import progress_bar
from btfcore.storage import atomic_output
from synthesis.btf import UBO_SIGNATURE, BTFWriter
from synthesis.compress import compress, factorize_channels

__all__ = [
    "SIGNATURE",
    "DRR_EPS",
    "COLOR_MODELS",
    "LOG_RGB",
    "DTYPES",
    "UBO2014File",
    "decode_color_model",
    "encode_color_model",
    "EXPORT_MODELS",
    "DEFAULT_EXPORT_MODEL",
    "import_ubo2014",
    "export_ubo2014",
]

SIGNATURE = UBO_SIGNATURE
log = logging.getLogger(__name__)
#: eps of the colour models with a log, fixed by the Bonn readers (not stored in the file).
DRR_EPS = 1e-5
#: Colour models we decode: number -> name as in Bonn's btflib.
COLOR_MODELS = {0: "RGB", 1: "YUV", 3: "PCA", 4: "YCoCg", 9: "Ylog_UV", 11: "Ylog_UdivY_VdivY", 12: "log RGB"}
#: Models the format knows but we do not decode (not linear RGB, or not 3 channels).
_UNSUPPORTED_MODELS = {2: "LAB", 5: "SPECTRAL", 6: "SPECTRAL_LINEAR", 10: "Ylog_Ulog_Vlog"}
LOG_RGB = 12
#: Colour models we write; 11 (as the Bonn database's files) is decoded by every public reader.
EXPORT_MODELS = (11, 0, LOG_RGB)
DEFAULT_EXPORT_MODEL = 11
#: Scalar types by their size byte.
_SCALARS = {2: np.dtype("<f2"), 4: np.dtype("<f4"), 8: np.dtype("<f8")}
#: Export precision names -> size byte.
DTYPES = {"half": 2, "single": 4}
#: Largest finite half float.
_HALF_MAX = 65504.0
_YUV_TO_RGB = np.array([[1.0, 0.0, 1.13983], [1.0, -0.39465, -0.5806], [1.0, 2.03211, 0.0]])
_RGB_TO_YUV = np.linalg.inv(_YUV_TO_RGB)
_YCOCG_TO_RGB = np.array([[1.0, 1.0, -1.0], [1.0, 0.0, 1.0], [1.0, -1.0, -1.0]])
#: Header version we write: 4 has the cosine flag, the XML string and channel names.
_HEADER_VERSION = 4
#: Fixed part of the meta-data header: size, version, three 80-byte strings, ppmm, RGB scale factors.
_META = struct.Struct("<II80s80s80sf3f")
_XML_EPS = re.compile(rb'<btfdome\b[^>]*\beps="([^"]+)"')
#: The colour space btfdome wrote into the XML; files from elsewhere do not say (linear RGB of unknown primaries).
_XML_COLOR_SPACE = re.compile(rb'<btfdome\b[^>]*\bcolor_space="([^"]+)"')
UNKNOWN_COLOR_SPACE = "linear-rgb"
#: Values per band when streaming SxV (4 MB of float32).
_BAND_VALUES = 1 << 20


class _Reader:
    """Sequential little-endian reads that turn a short read into a FormatError naming the file."""

    def __init__(self, f, path, size):
        self.f, self.path, self.size = f, path, size

    def take(self, n, what):
        # Checked before reading, so that a damaged length field cannot ask for gigabytes.
        data = self.f.read(n) if self.f.tell() + n <= self.size else b""
        if len(data) != n:
            raise FormatError(
                f"{self.path}: file is truncated (ends inside the {what}); the download or copy is incomplete"
            )
        return data

    def unpack(self, fmt, what):
        s = struct.Struct("<" + fmt)
        values = s.unpack(self.take(s.size, what))
        return values[0] if len(values) == 1 else values


def _directions(theta_phi):
    """(n, 2) polar angle and azimuth (radians) -> (n, 3) unit vectors, z = surface normal."""
    theta, phi = np.asarray(theta_phi, np.float64).T
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


def _angles(dirs):
    """(n, 3) unit vectors -> (n, 2) float32 polar angle and azimuth in radians."""
    dirs = np.asarray(dirs, np.float64)
    theta = np.arccos(np.clip(dirs[:, 2], -1.0, 1.0))
    phi = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), 2 * np.pi)
    return np.stack([theta, phi], axis=1).astype(np.float32)


def decode_color_model(values, model, mean=None, matrix=None, eps=DRR_EPS):
    """Channel values (3, ...) of a DFMF colour model -> linear RGB (3, ...) float32 (btflib's definitions).

    `mean` (3,) and `matrix` (3, 3, row-major as stored) are used by the PCA
    model only (RGB = c @ matrix + mean); `eps` by the models with a log.
    For model 0 the result is `values` itself when that is float32.
    """
    # float32 throughout: a tile holds up to 128 MB of values, float64 copies would triple that.
    c, eps = np.asarray(values, np.float32), np.float32(eps)
    yuv, ycocg = _YUV_TO_RGB.astype(np.float32), _YCOCG_TO_RGB.astype(np.float32)
    if model == 0:
        rgb = c
    elif model == 1:
        rgb = np.tensordot(yuv, c, 1)
    elif model == 3:
        offset = np.reshape(np.asarray(mean, np.float32), (3,) + (1,) * (c.ndim - 1))
        rgb = np.tensordot(np.asarray(matrix, np.float32).T, c, 1) + offset
    elif model == 4:
        rgb = np.tensordot(ycocg, c, 1)
    elif model == 9:
        rgb = np.tensordot(yuv, np.stack([np.exp(c[0]) - eps, c[1], c[2]]), 1)
    elif model == 11:
        y = np.exp(c[0]) - eps
        rgb = np.tensordot(yuv, np.stack([y, c[1] * (y + eps), c[2] * (y + eps)]), 1)
    elif model == LOG_RGB:
        rgb = np.exp(c) - eps
    else:
        raise FormatError(_unsupported_model_message(model))
    return rgb


def _unsupported_model_message(model):
    name = _UNSUPPORTED_MODELS.get(model)
    what = f"colour model {model} ({name})" if name else f"unknown colour model {model}"
    known = ", ".join(f"{k} ({v})" for k, v in COLOR_MODELS.items())
    return f"{what} is not supported; btfdome decodes {known}"


class _Channel:
    """One channel's factors: S (k,), U (rows, k) in memory as float32, SxV (texels, k) memory-mapped."""

    def __init__(self, path, dtype, k, rows, cols, offset):
        self.dtype, self.k = dtype, k
        size = dtype.itemsize
        self.S = np.fromfile(path, dtype, count=k, offset=offset).astype(np.float64)
        u_offset = offset + k * size
        self.U = np.fromfile(path, dtype, count=rows * k, offset=u_offset).reshape(rows, k).astype(np.float32)
        self.sxv_offset = u_offset + rows * k * size
        self.SxV = np.memmap(path, dtype, mode="r", offset=self.sxv_offset, shape=(cols, k))
        self.end = self.sxv_offset + cols * k * size


class _RadianceView:
    """The `radiance[view, light, rows, cols]` indexing that the compressor's eps estimate uses."""

    def __init__(self, source):
        self.source = source
        self.shape = (source.n_views, source.n_lights, source.height, source.width, 3)

    def __getitem__(self, key):
        view, light, rows, cols = key
        region = Region(
            cols.start or 0,
            rows.start or 0,
            (cols.stop or self.shape[3]) - (cols.start or 0),
            (rows.stop or self.shape[2]) - (rows.start or 0),
        )
        return self.source.decode(np.array([view * self.source.n_lights + light]), region)[0]


class UBO2014File:
    """A DFMF file opened for reading: header parsed and checked, factors memory-mapped.

    Reads like a measurement (`read_region`, `image`, `tiles`, directions),
    decoding RGB through the file's colour model, so it can be compressed
    directly; `channels` gives the raw factors.
    """

    tile = (128, 128)

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file")
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            r = _Reader(f, self.path, size)
            self._read_signature(r)
            self._read_header(r)
            self.channels = [self._read_channel(r, c, size) for c in range(3)]
        if self.channels[-1].end != size:
            raise FormatError(
                f"{self.path}: {size - self.channels[-1].end} unexpected bytes after the last "
                "channel; not a DFMF file this reader understands"
            )
        self.radiance = _RadianceView(self)

    def _read_channel(self, r, c, size):
        """Check channel c's header at the reader's position; map its factors and seek past them."""
        scalar = r.unpack("B", f"channel {c} header")
        if scalar not in _SCALARS:
            raise FormatError(f"{self.path}: channel {c} has scalar size {scalar}; expected 2, 4 or 8 bytes")
        k, rows, cols = r.unpack("3I", f"channel {c} header")
        n = self.n_views * self.n_lights
        if rows != n or cols != self.height * self.width:
            raise FormatError(
                f"{self.path}: channel {c} is a {rows} x {cols} matrix; expected "
                f"{n} x {self.height * self.width} (views x lights, texels)"
            )
        if k == 0:
            raise FormatError(f"{self.path}: channel {c} has no components")
        start = r.f.tell()
        end = start + (k + (rows + cols) * k) * scalar
        if end > size:
            raise FormatError(
                f"{self.path}: file is truncated: channel {c} needs {end} bytes, "
                f"the file has {size}; the download or copy is incomplete"
            )
        r.f.seek(end)
        return _Channel(self.path, _SCALARS[scalar], k, rows, cols, start)

    def _read_signature(self, r):
        head = r.f.read(len(SIGNATURE))
        if head != SIGNATURE:
            if head[:1] == b"!" and head[1:5] in (b"FMF1", b"FMF0", b"BDIF", b"PVF0", b"DFMF"):
                raise FormatError(
                    f"{self.path} is a Bonn BTF of another kind (signature "
                    f"{head.decode('latin-1')!r}); only {SIGNATURE.decode()} (DFMF) is supported"
                )
            raise FormatError(f"{self.path} is not a UBO2014 DFMF file (no {SIGNATURE.decode()} signature)")

    def _read_header(self, r):
        start = r.f.tell()
        meta = r.unpack(_META.format[1:], "meta-data header")
        header_size, version = meta[0], meta[1]
        self.measurement_setup, self.image_sensor, self.light_source = (
            s.split(b"\0", 1)[0].decode("latin-1") for s in meta[2:5]
        )
        self.ppmm, self.rgb_scale = meta[5], tuple(meta[6:9])
        self.cosine_flag = bool(r.unpack("I", "meta-data header")) if version > 1 else False
        self.xml = r.take(r.unpack("I", "meta-data header"), "XML string") if version > 2 else b""
        names = ["R", "G", "B"]
        if version > 3:
            n_channels = r.unpack("I", "meta-data header")
            if n_channels != 3:
                raise FormatError(f"{self.path} has {n_channels} colour channels; btfdome reads 3-channel files")
            names = [r.take(r.unpack("I", "channel names"), "channel names").decode("latin-1") for _ in range(3)]
        self.channel_names = names
        if r.f.tell() - start != header_size:
            raise FormatError(
                f"{self.path}: the meta-data header says {header_size} bytes but holds "
                f"{r.f.tell() - start}; the file is damaged or of an unknown version"
            )
        n_views = r.unpack("I", "direction list")
        if n_views == 0:
            raise FormatError(f"{self.path} has no views")
        views, lights = [], None
        for v in range(n_views):
            views.append(r.unpack("2f", "direction list"))
            n_lights = r.unpack("I", "direction list")
            angles = np.frombuffer(r.take(8 * n_lights, "direction list"), "<f4").reshape(n_lights, 2)
            if lights is None:
                lights = angles
            elif angles.shape != lights.shape or not np.allclose(angles, lights, atol=1e-6):
                raise FormatError(
                    f"{self.path}: view {v} has a different light list from view 0; "
                    "btfdome needs the same lights for every view"
                )
        if len(lights) == 0:
            raise FormatError(f"{self.path} has no lights")
        self.view_dirs, self.light_dirs = _directions(views), _directions(lights)
        self.width, self.height = r.unpack("2I", "texture size")
        if self.width == 0 or self.height == 0:
            raise FormatError(f"{self.path} has an empty texture ({self.width}x{self.height})")
        n_rotations = r.unpack("I", "rotations")
        r.take(36 * n_rotations, "rotations")
        self.num_components = r.unpack("I", "DFMF header")
        self.color_model = r.unpack("i", "DFMF header")
        self.color_mean = np.array(r.unpack("3f", "DFMF header"))
        self.color_matrix = np.array(r.unpack("9f", "DFMF header")).reshape(3, 3)
        if self.color_model not in COLOR_MODELS:
            raise FormatError(f"{self.path}: {_unsupported_model_message(self.color_model)}")
        found = _XML_EPS.search(self.xml)
        self.eps = float(found.group(1)) if found else DRR_EPS
        found = _XML_COLOR_SPACE.search(self.xml)
        self.color_space = found.group(1).decode("utf-8", "replace") if found else UNKNOWN_COLOR_SPACE

    n_views = property(lambda self: len(self.view_dirs))
    n_lights = property(lambda self: len(self.light_dirs))
    texel_pitch_mm = property(lambda self: 1.0 / self.ppmm if self.ppmm > 0 else None)

    @property
    def provenance(self):
        return {
            "format": "ubo2014-dfmf",
            "file": str(self.path),
            "color_model": self.color_model,
            "components": [ch.k for ch in self.channels],
            "scalar_bytes": [ch.dtype.itemsize for ch in self.channels],
            "measurement_setup": self.measurement_setup,
            "rgb_scale_factor": list(self.rgb_scale),
        }

    def tiles(self, region=None, tile=None):
        region = region or Region.full(self.height, self.width)
        region.check_inside(self.height, self.width, f"the BTF {self.path.name}")
        return list(tiles(region, tile or self.tile))

    def sxv(self, c, region):
        """Channel c's SxV for a region: (k, h * w) float32."""
        rows, cols = region.slices
        block = self.channels[c].SxV.reshape(self.height, self.width, -1)[::-1][rows, cols]
        return np.ascontiguousarray(block.reshape(-1, self.channels[c].k).T, dtype=np.float32)

    def decode(self, lv, region):
        """Linear RGB for rows `lv` (view * n_lights + light) over a region: (len(lv), h, w, 3) float32."""
        region.check_inside(self.height, self.width, f"the BTF {self.path.name}")
        values = np.stack([self.channels[c].U[lv] @ self.sxv(c, region) for c in range(3)])
        rgb = decode_color_model(values, self.color_model, self.color_mean, self.color_matrix, self.eps)
        if self.cosine_flag:
            cos_light = np.maximum(self.light_dirs[lv % self.n_lights, 2], 1e-6).astype(np.float32)
            rgb = rgb / cos_light[None, :, None]
        rgb = np.maximum(rgb, 0.0)  # lossy factors may dip below zero; radiance cannot
        return rgb.reshape(3, len(lv), region.h, region.w).transpose(1, 2, 3, 0)

    def read_region(self, region):
        """All directions for a region: (n_views, n_lights, h, w, 3) float32 linear RGB."""
        rgb = self.decode(np.arange(self.n_views * self.n_lights), region)
        return rgb.reshape(self.n_views, self.n_lights, region.h, region.w, 3)

    def image(self, view, light):
        """Linear RGB image (H, W, 3) for one (view, light) index pair."""
        return self.decode(np.array([view * self.n_lights + light]), Region.full(self.height, self.width))[0]

    def is_exact_log(self):
        """True when the file is our representation as it stands (log RGB, no cosine factor)."""
        return self.color_model == LOG_RGB and not self.cosine_flag

    def shared_basis(self):
        """True when the three channels have the same SxV (a joint factorization such as ours)."""
        first = self.channels[0]
        if any(ch.k != first.k or ch.dtype != first.dtype for ch in self.channels[1:]):
            return False
        band = max(1, _BAND_VALUES // first.k)
        return all(
            np.array_equal(first.SxV[i : i + band], ch.SxV[i : i + band])
            for ch in self.channels[1:]
            for i in range(0, len(first.SxV), band)
        )


def import_ubo2014(path, out, *, components=None, compress_options=None, overwrite=False, progress=True):
    """Import a DFMF file at `path` as a compressed BTF at `out`.

    Log-RGB files map exactly (see the module docstring); other colour
    models are decoded and re-fitted with `synthesis.compress.compress` at
    `components` (default: the file's largest channel k), passing
    `compress_options` (client, seed, ...) through. Returns a dict with
    mode ("exact" or "refit"), components, eps, color_model, views, lights, size.
    """
    src = UBO2014File(path)
    info = {
        "color_model": src.color_model,
        "color_model_name": COLOR_MODELS[src.color_model],
        "views": src.n_views,
        "lights": src.n_lights,
        "size": [src.width, src.height],
    }
    if src.is_exact_log():
        if components is not None:
            raise InputError(
                "--components applies only to files that need a re-fit; this log-RGB file "
                "is imported exactly with its own components"
            )
        k = _import_exact(src, out, overwrite, progress)
        return {"mode": "exact", "components": k, "eps": src.eps, **info}
    k = components or max(ch.k for ch in src.channels)
    stats = compress(src, out, components=k, overwrite=overwrite, progress=progress, **(compress_options or {}))
    return {"mode": "refit", **stats, **info}


def _import_exact(src, out, overwrite, progress):
    """Write the file's log-RGB factors as our U and SV; returns k."""
    nv, nl = src.n_views, src.n_lights
    shared = src.shared_basis()
    ks = [src.channels[0].k] if shared else [ch.k for ch in src.channels]
    offsets = np.concatenate([[0], np.cumsum(ks)])
    U = np.zeros((nv * nl, 3, offsets[-1]), np.float32)
    for c, ch in enumerate(src.channels):
        block = slice(0, ks[0]) if shared else slice(offsets[c], offsets[c + 1])
        U[:, c, block] = ch.U
    provenance = {
        "stage": "import",
        "source_provenance": src.provenance,
        "mode": "exact",
        "shared_basis": shared,
        "btfdome_version": __version__,
    }
    with BTFWriter(
        out,
        U.reshape(nv, nl, 3, -1),
        (src.height, src.width),
        src.view_dirs,
        src.light_dirs,
        src.eps,
        texel_pitch_mm=src.texel_pitch_mm,
        color_space=src.color_space,
        provenance=provenance,
        overwrite=overwrite,
    ) as writer:
        parts = range(1) if shared else range(3)
        for t in progress_bar(src.tiles(tile=writer.SV.chunks[1:]), desc="import: SV", enabled=progress, unit="tile"):
            rows, cols = t.slices
            for c in parts:
                writer.SV[offsets[c] : offsets[c + 1], rows, cols] = src.sxv(c, t).reshape(-1, t.h, t.w)
    return int(offsets[-1])


def _meta_header(btf, xml, names):
    """The meta-data header bytes (size, version, strings, ppmm, scale, cosine flag, XML, channel names)."""
    tail = struct.pack("<II", 0, len(xml)) + xml + struct.pack("<I", len(names))
    tail += b"".join(struct.pack("<I", len(n)) + n for n in names)
    pitch = btf.texel_pitch_mm
    ppmm = 1.0 / pitch if pitch else 0.0
    fixed_size = _META.size + len(tail)
    return (
        _META.pack(fixed_size, _HEADER_VERSION, b"btfdome " + __version__.encode(), b"", b"", ppmm, 1.0, 1.0, 1.0)
        + tail
    )


def encode_color_model(rgb, model, eps=DRR_EPS):
    """Linear RGB (3, ...) -> channel values (3, ...) float32 of colour model 0 or 11; inverts `decode_color_model`.

    Negative RGB is clipped to 0. Model 11: c0 = log(Y + eps), c1 = U / (Y + eps), c2 = V / (Y + eps)
    (Bonn's YUV); the chroma ratios are bounded (|c1| < 3.9, |c2| < 2.1) for RGB >= 0.
    """
    rgb = np.maximum(np.asarray(rgb, np.float32), np.float32(0))
    if model == 0:
        return rgb
    if model != 11:
        raise InputError(f"colour model {model} cannot be encoded; choose one of {', '.join(map(str, EXPORT_MODELS))}")
    yuv = np.tensordot(_RGB_TO_YUV.astype(np.float32), rgb, 1)
    y = np.maximum(yuv[0], np.float32(0)) + np.float32(eps)
    return np.stack([np.log(y), yuv[1] / y, yuv[2] / y])


def export_ubo2014(
    btf, out, *, color_model=DEFAULT_EXPORT_MODEL, components=None, dtype="half", seed=0, overwrite=False, progress=True
):
    """Write the compressed BTF `btf` as a DFMF file at `out` in colour model 11 (default), 0 or 12.

    Model 12 (log RGB) writes our factors exactly (up to `dtype`); models 11
    and 0 re-fit each channel with `components` (default: the BTF's k) by
    `synthesis.compress.factorize_channels`, then decode the written file and
    compare it with the BTF. `dtype` is "half" or "single". Returns a dict
    with bytes, components, dtype, eps, color_model, max_abs (largest stored
    magnitude), max_value (largest radiance), and for a re-fit refit_rms
    (relative RMS error over all values) and refit_worst_image_rms (the
    largest relative RMS of one (view, light) image), both also in the file's XML.
    """
    if dtype not in DTYPES:
        raise InputError(f"unknown --dtype '{dtype}'; choose one of {', '.join(DTYPES)}")
    if color_model not in EXPORT_MODELS:
        known = ", ".join(f"{m} ({COLOR_MODELS[m]})" for m in EXPORT_MODELS)
        raise InputError(f"unknown --color-model {color_model}; choose one of {known}")
    if color_model == LOG_RGB:
        if components is not None:
            raise InputError(
                "--components applies only to a re-fit (colour models 11 and 0); model 12 keeps the BTF's k"
            )
        return _export_log_rgb(btf, out, dtype, overwrite, progress)
    return _export_refit(btf, out, color_model, components or btf.components, dtype, seed, overwrite, progress)


def _file_header(btf, xml, model, k):
    """Signature, meta-data header, directions, texture size and the DFMF header for colour model `model`."""
    header = bytearray(SIGNATURE)
    header += _meta_header(btf, xml, [b"R", b"G", b"B"] if model in (0, LOG_RGB) else [b"Y", b"U", b"V"])
    header += struct.pack("<I", btf.n_views)
    light_angles = _angles(btf.light_dirs).tobytes()
    for angles in _angles(btf.view_dirs):
        header += angles.tobytes() + struct.pack("<I", btf.n_lights) + light_angles
    header += struct.pack("<III", btf.width, btf.height, 0)
    header += struct.pack("<Ii3f9f", k, model, 0.0, 0.0, 0.0, *np.eye(3).ravel())
    return header


def _xml(btf, eps, extra=""):
    return (
        f'<btfdome version={quoteattr(__version__)} eps="{eps!r}" '
        f"color_space={quoteattr(btf.color_space or '')}{extra}/>"
    ).encode()


def _export_log_rgb(btf, out, dtype, overwrite, progress):
    """Colour model 12: channel c gets U[:, :, c, :] as its U (rows view * n_lights + light) and SV as its
    SxV (texel y * W + x, y counted from our last row up, as btf.hh reads it); S holds the norms of SV's rows."""
    scalar = DTYPES[dtype]
    np_dtype = _SCALARS[scalar]
    nv, nl, _, k = btf.U.shape
    H, W = btf.height, btf.width
    header = _file_header(btf, _xml(btf, btf.eps), LOG_RGB, k)
    log.info(
        "colour model 12: the BTF's U (per channel) and its SV (as every channel's SxV) as they are, k = %d; "
        "its eps %.3g goes into the XML (readers that fix eps at %g see the radiance plus %.3g)",
        k,
        btf.eps,
        DRR_EPS,
        btf.eps - DRR_EPS,
    )
    band_rows = max(1, _BAND_VALUES // (k * W))
    sq_norms = np.zeros(k)
    max_abs = float(np.abs(btf.U).max())
    with atomic_output(out, overwrite, remove_stale=True) as tmp, open(tmp, "wb") as f:
        f.write(header)
        s_positions = []
        for c in range(3):
            f.write(struct.pack("<BIII", scalar, k, nv * nl, H * W))
            s_positions.append(f.tell())
            f.write(np.zeros(k, np_dtype).tobytes())
            f.write(_cast(btf.U[:, :, c, :].reshape(nv * nl, k), np_dtype, "U").tobytes())
            # The file's texel rows run bottom-up: bands from our last row up, each flipped.
            for y1 in progress_bar(
                range(H, 0, -band_rows), desc=f"export: channel {'RGB'[c]}", enabled=progress, unit="band"
            ):
                band = np.asarray(btf.SV[:, max(0, y1 - band_rows) : y1, :][:, ::-1], np.float32).reshape(k, -1).T
                if c == 0:
                    sq_norms += (band.astype(np.float64) ** 2).sum(axis=0)
                    max_abs = max(max_abs, float(np.abs(band).max()))
                f.write(_cast(band, np_dtype, "SV").tobytes())
        for pos in s_positions:
            f.seek(pos)
            f.write(np.sqrt(sq_norms).astype(np_dtype).tobytes())
        size = f.seek(0, 2)
    return {
        "bytes": size,
        "components": k,
        "dtype": dtype,
        "eps": btf.eps,
        "color_model": LOG_RGB,
        "color_model_name": COLOR_MODELS[LOG_RGB],
        "max_abs": max_abs,
    }


def _export_refit(btf, out, model, k, dtype, seed, overwrite, progress):
    """Colour models 11 and 0: re-fit each channel, write the factors, then measure the file against the BTF."""
    scalar = DTYPES[dtype]
    np_dtype = _SCALARS[scalar]
    nv, nl = btf.n_views, btf.n_lights
    H, W = btf.height, btf.width

    def transform(block):
        rgb = np.moveaxis(block, -1, 0).reshape(3, nv * nl, -1)
        return encode_color_model(rgb, model)

    if model == 11:
        encoding = f"log luminance (eps {DRR_EPS:g}, as the Bonn readers fix it) and chroma ratios U/Y, V/Y"
    else:
        encoding = "linear RGB"
    log.info(
        "colour model %d: the BTF (k = %d, eps %.3g) decoded to linear RGB tile by tile, encoded as %s, each "
        "channel re-fitted to k = %d (randomized SVD, seed %d)",
        model,
        btf.components,
        btf.eps,
        encoding,
        k,
        seed,
    )
    U, S, tiles, projections = factorize_channels(btf, transform, k, seed=seed, progress=progress)
    for name, s in zip("YUV" if model == 11 else "RGB", S):
        log.info(
            "re-fit, channel %s: singular values %.4g .. %.4g (the last %.2g of the first)",
            name,
            s[0],
            s[-1],
            s[-1] / s[0] if s[0] > 0 else 0.0,
        )
    placeholder = _format_error(0.0)
    xml = _xml(btf, DRR_EPS, f' refit_rms="{placeholder}" refit_worst_image_rms="{placeholder}"')
    header = _file_header(btf, xml, model, k)
    max_abs = float(np.abs(U).max())
    with atomic_output(out, overwrite, remove_stale=True) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            sxv_offsets = []
            for c in range(3):
                f.write(struct.pack("<BIII", scalar, k, nv * nl, H * W))
                # S is informative (no reader uses it); a large matrix's exceed half floats, so it is clipped.
                f.write(np.minimum(S[c], np.finfo(np_dtype).max).astype(np_dtype).tobytes())
                f.write(_cast(U[c], np_dtype, "U").tobytes())
                sxv_offsets.append(f.tell())
                f.seek(H * W * k * np_dtype.itemsize, 1)
            f.truncate()
        maps = [np.memmap(tmp, np_dtype, mode="r+", offset=o, shape=(H, W, k)) for o in sxv_offsets]
        sxv = [m[::-1] for m in maps]  # indexed by our rows; the file's run bottom-up
        for t, values in projections:
            rows, cols = t.slices
            max_abs = max(max_abs, float(np.abs(values).max()))
            for c in range(3):
                sxv[c][rows, cols] = _cast(values[c].T, np_dtype, "SxV").reshape(t.h, t.w, k)
        for m in maps:
            m.flush()
        del sxv, maps
        errors = _refit_errors(btf, tmp, tiles, progress)
        _patch_xml(tmp, len(SIGNATURE), xml, placeholder, errors)
        size = Path(tmp).stat().st_size
    return {
        "bytes": size,
        "components": k,
        "dtype": dtype,
        "eps": DRR_EPS,
        "color_model": model,
        "color_model_name": COLOR_MODELS[model],
        "max_abs": max_abs,
        **errors,
    }


def _describe(direction):
    theta, phi = to_theta_phi(direction)
    return f"{float(theta):.1f},{float(phi):.1f}"


def _format_error(value):
    """Fixed-width text of an error, so that the XML string can be patched in place."""
    return f"{value:.6e}"


def _refit_errors(btf, path, tiles, progress):
    """Relative RMS errors of the DFMF file at `path` (decoded by `UBO2014File`) against `btf`, and its peak;
    over `tiles` (the re-fit's, sized so that one tile's data fits its memory bound)."""
    written = UBO2014File(path)
    err = np.zeros((btf.n_views, btf.n_lights))
    ref = np.zeros_like(err)
    peak = 0.0
    for t in progress_bar(tiles, desc="export: refit error", enabled=progress, unit="tile"):
        truth = btf.read_region(t).astype(np.float64)
        err += ((written.read_region(t) - truth) ** 2).sum(axis=(2, 3, 4))
        ref += (truth**2).sum(axis=(2, 3, 4))
        peak = max(peak, float(truth.max()))
    per_image = np.sqrt(err / np.maximum(ref, np.finfo(float).tiny))
    v, l = np.unravel_index(int(np.argmax(per_image)), per_image.shape)
    log.info(
        "re-fit error per image: median %.3f%%; the worst image is view %d (%s), light %d (%s)",
        100 * float(np.median(per_image)),
        v,
        _describe(btf.view_dirs[v]),
        l,
        _describe(btf.light_dirs[l]),
    )
    return {
        "refit_rms": float(np.sqrt(err.sum() / max(ref.sum(), np.finfo(float).tiny))),
        "refit_worst_image_rms": float(per_image.max()),
        "max_value": peak,
    }


def _patch_xml(path, header_start, xml, placeholder, errors):
    """Write the measured errors over the XML placeholders (same width, so no byte moves)."""
    text = xml
    for key in ("refit_rms", "refit_worst_image_rms"):
        text = text.replace(f'{key}="{placeholder}"'.encode(), f'{key}="{_format_error(errors[key])}"'.encode())
    with open(path, "r+b") as f:
        # The XML string follows the fixed meta-data fields, the cosine flag and its length.
        f.seek(header_start + _META.size + 8)
        f.write(text)


def _cast(values, dtype, what):
    """values as `dtype`, raising DataError instead of overflowing half floats to infinity."""
    if dtype.itemsize == 2 and values.size and float(np.abs(values).max()) > _HALF_MAX:
        raise DataError(
            f"{what} has values up to {float(np.abs(values).max()):.4g}, beyond half floats "
            f"({_HALF_MAX:g}); export with --dtype single"
        )
    if not math.isfinite(float(np.abs(values).max(initial=0.0))):
        raise DataError(f"{what} contains NaN or infinite values; the compressed BTF is damaged")
    return np.ascontiguousarray(values, dtype)
