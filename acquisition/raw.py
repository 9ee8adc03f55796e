"""Linear decoding of camera RAW files through LibRaw (rawpy), with saturation masks.

Values are linear in the light that reached the sensor: 0 at the black level,
1 at the white level, in the camera's own RGB (no colour conversion, no gamma,
no automatic brightness or maximum adjustment, white balance only when a
calibrated one is given). Only Bayer sensors (2x2 colour filter) are read.
`docs/imaging.md` shows the measurements behind each setting.
"""

import io
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rawpy
import tifffile

from acquisition.dng import CFA_PATTERNS, MIN_DNG_SIDE, XYZ_TO_LINEAR_SRGB, dng_bytes
from btfcore.errors import DataError, FormatError, InputError

__all__ = ["SATURATION_FRACTION", "RawImage", "decode_linear", "check_raw"]

#: A raw site counts as saturated from this fraction of the black-to-white range upwards: real
#: sensors clip a little below their nominal white level, and a false "saturated" only costs a sample.
SATURATION_FRACTION = 0.99
#: Full-size demosaicing (AHD) reads sites up to 2 pixels away, so saturation spreads that far.
_DEMOSAIC_REACH_PX = 2
_OUTPUT_MAX = 65535.0
#: Sites a crop keeps beyond its window on every side. A crop's edges are interpolated as borders (5 sites) and
#: AHD reads a site or two further: from a margin of 6 on, the window's pixels equal the whole photo's
#: (measured on a simulated and the real Canon DNG; tests/acquisition/test_raw_window.py); 16 for safety.
_CROP_MARGIN = 16
#: A DNG's colour tags (ColorMatrix1/2, CameraCalibration1/2, AnalogBalance, CalibrationIlluminant1/2): a crop
#: carries them as they are, so that LibRaw derives the same camera-to-RGB matrix to the last bit.
_DNG_COLOR_TAGS = (50721, 50722, 50723, 50724, 50727, 50778, 50779)
_EXPOSURE_TIME_TAG = 33434


@dataclass(frozen=True, eq=False)
class RawImage:
    """One decoded RAW photograph.

    Attributes
    ----------
    rgb : float32 (H, W, 3)
        Linear camera RGB, 0 = black level, 1 = white level, clipped to [0, 1].
    saturated : bool (H, W)
        True where any channel of the pixel came from a (nearly) saturated raw site.
    exposure_s : float or None
        ExposureTime from the file's TIFF/EXIF tags, seconds; None when absent or zero.
    black_level, white_level : float
        Raw digital numbers (black level averaged over the 2x2 colour sites).
    camera : str
        "Make Model" (or the DNG UniqueCameraModel).
    black_level_per_channel : tuple of 4 floats
        LibRaw's per-site black levels.
    path : str
        The file it came from.
    """

    rgb: np.ndarray = field(repr=False)
    saturated: np.ndarray = field(repr=False)
    exposure_s: float | None
    black_level: float
    white_level: float
    camera: str
    black_level_per_channel: tuple = ()
    path: str = ""


def _open_error(path, e):
    reason = e.args[0] if e.args else type(e).__name__
    if isinstance(reason, bytes):  # LibRaw's messages arrive as bytes
        reason = reason.decode(errors="replace")
    return FormatError(f"{path}: not a complete, readable camera RAW file ({reason}); copy or shoot it again")


def _with_subifds(pages):
    """The pages and, recursively, their SubIFDs (where many DNGs keep the full-size raw)."""
    for page in pages:
        yield page
        if page.subifds:
            yield from _with_subifds(tifffile.TiffPages(page))


def _tiff_facts(path):
    """(camera, exposure_s, colour tags) from a TIFF-based raw (DNG, CR2, NEF, ...); raise FormatError if
    truncated. The colour tags: IFD 0's `_DNG_COLOR_TAGS` as (code, type, count, value), for a crop's DNG.

    Returns (None, None, ()) for raws that are not TIFF files (LibRaw still reads them).
    """
    size = path.stat().st_size
    try:
        with tifffile.TiffFile(path) as tf:
            pages = list(tf.pages)
            for page in _with_subifds(pages):
                offsets = page.dataoffsets or ()
                counts = page.databytecounts or ()
                for offset, count in zip(offsets, counts):
                    if offset + count > size:
                        raise FormatError(
                            f"{path}: file is truncated (image data reaches byte "
                            f"{offset + count}, file has {size}); copy or shoot it again"
                        )
            tags = pages[0].tags
            exif = tags.get(34665)
            exif = exif.value if exif is not None else {}
            exposure = tags.get(_EXPOSURE_TIME_TAG)
            exposure = exposure.value if exposure is not None else exif.get("ExposureTime")
            make, model = (str(tags[c].value).strip() if c in tags else "" for c in (271, 272))
            unique = tags.get(50708)
            color_tags = tuple((t.code, int(t.dtype), t.count, t.value) for t in tags if t.code in _DNG_COLOR_TAGS)
    except FormatError:
        raise
    except (tifffile.TiffFileError, ValueError, OSError, IndexError, KeyError, TypeError):
        return None, None, ()
    camera = model if model.lower().startswith(make.lower()) else f"{make} {model}".strip()
    if not camera and unique is not None:
        camera = str(unique.value).strip()
    seconds = None
    if isinstance(exposure, tuple) and len(exposure) == 2 and exposure[1]:
        seconds = exposure[0] / exposure[1]
    elif isinstance(exposure, (int, float)):
        seconds = float(exposure)
    return camera or None, (seconds if seconds and seconds > 0 else None), color_tags


def _existing(path):
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    return path


def _check_bayer(path, raw):
    pattern = np.asarray(raw.raw_pattern)
    if pattern.shape != (2, 2) or raw.num_colors != 3:
        raise FormatError(
            f"{path}: sensor layout {pattern.shape} with {raw.num_colors} colours is not a "
            "Bayer 2x2 RGB mosaic; btfdome reads Bayer raws only"
        )


def check_raw(path):
    """Verify that `path` is a complete raw file LibRaw can unpack; raise `FormatError` otherwise.

    Reads every byte of image data (TIFF strip extents are checked first, so a
    truncated DNG is reported without LibRaw printing to stderr).
    """
    path = _existing(path)
    _tiff_facts(path)
    try:
        with rawpy.imread(str(path)) as raw:
            _check_bayer(path, raw)
            image = raw.raw_image_visible
            if image.size == 0:
                raise FormatError(f"{path}: raw file has no image data; copy or shoot it again")
    except FormatError:
        raise
    except (rawpy.LibRawError, OSError, ValueError) as e:
        raise _open_error(path, e) from e


def _white_balance_list(white_balance):
    if white_balance is None:
        return [1.0, 1.0, 1.0, 1.0]
    wb = [float(v) for v in white_balance]
    if len(wb) == 3:
        wb.append(wb[1])
    if len(wb) != 4 or not all(np.isfinite(v) and v > 0 for v in wb):
        raise InputError(f"white balance must be 3 (R, G, B) or 4 (R, G, B, G2) positive numbers, got {white_balance}")
    return wb


def _saturated_sites(raw, box):
    """Bool (h, w) of the visible raw sites in `box` (y0, y1, x0, x1) at or above the saturation threshold."""
    y0, y1, x0, x1 = box
    image = raw.raw_image_visible[y0:y1, x0:x1]
    black = np.asarray(raw.black_level_per_channel, dtype=np.float64)[raw.raw_colors_visible[y0:y1, x0:x1]]
    threshold = black + SATURATION_FRACTION * (float(raw.white_level) - black)
    return image >= threshold


def _crop_span(lo, hi, n, half_size):
    """Sites [a, b) of one axis (n sites) whose crop decodes output pixels [lo, hi) as the whole photo does."""
    if half_size:  # one pixel per 2x2 sites, nothing interpolated: the window's own sites
        a, b = 2 * lo, min(n, 2 * hi)
    else:
        a, b = max(0, lo - _CROP_MARGIN), min(n, hi + _CROP_MARGIN)
    b = min(n, max(b, a + MIN_DNG_SIDE))
    a = min(a, b - MIN_DNG_SIDE)  # LibRaw's smallest raw
    return max(0, a) // 2 * 2, b  # an even start keeps the CFA's phase


def _crop_box(sites_shape, window, half_size):
    """Sites (y0, y1, x0, x1) of the crop whose decoding holds `window` (x0, y0, x1, y1, output pixels) as the
    whole photo's decoding does: the whole photo where `window` is None."""
    h, w = sites_shape
    if window is None:
        return 0, h, 0, w
    x0, y0, x1, y1 = (int(v) for v in window)
    return (*_crop_span(y0, y1, h, half_size), *_crop_span(x0, x1, w, half_size))


def _check_window(path, window, out_shape):
    """Raise InputError unless `window` (x0, y0, x1, y1) is a non-empty part of an output of `out_shape`."""
    h, w = out_shape
    if len(window) != 4 or not (0 <= window[0] < window[2] <= w and 0 <= window[1] < window[3] <= h):
        raise InputError(f"{path}: window {tuple(window)} (x0, y0, x1, y1) is not inside its {w}x{h} pixels")


def _crop_dng(raw, box, color_tags):
    """The DNG file (bytes) of the raw sites in `box` (y0, y1, x0, x1; y0 and x0 even): the same mosaic, CFA
    phase, per-site black and white levels, and the source's `color_tags` (`_tiff_facts`) or, for a raw
    without them, a colour matrix that gives LibRaw nearly the same camera-to-RGB matrix. AHD judges its
    interpolation directions in CIELab through that matrix; with another one, near-ties go the other way."""
    y0, y1, x0, x1 = box
    colors = raw.raw_colors_visible[y0 : y0 + 2, x0 : x0 + 2].ravel()
    letters = raw.color_desc.decode()
    pattern = tuple("RGB".index(letters[c]) for c in colors)
    cfa = next(name for name, sites in CFA_PATTERNS.items() if sites == pattern)
    rgb_cam = np.asarray(raw.color_matrix, dtype=np.float64)[:, :3]
    return dng_bytes(
        raw.raw_image_visible[y0:y1, x0:x1],
        cfa=cfa,
        black_level=[raw.black_level_per_channel[c] for c in colors],
        white_level=int(raw.white_level),
        color_matrix=np.linalg.pinv(rgb_cam) @ XYZ_TO_LINEAR_SRGB,
        color_tags=color_tags,
    )


def _postprocess(raw, white_balance, half_size):
    """LibRaw's linear, unscaled 16-bit output (H, W, 3) of an open raw (settings: docs/imaging.md)."""
    return raw.postprocess(
        gamma=(1, 1),
        no_auto_bright=True,
        output_bps=16,
        use_camera_wb=False,
        use_auto_wb=False,
        user_wb=white_balance,
        output_color=rawpy.ColorSpace.raw,
        adjust_maximum_thr=0.0,
        user_flip=0,
        half_size=half_size,
        highlight_mode=rawpy.HighlightMode.Clip,
    )


def _pixel_mask(path, sites, shape, half_size):
    """Saturation per output pixel (shape[:2]) from per-site saturation (H, W)."""
    h, w = shape[:2]
    if half_size:
        padded = np.zeros((2 * h, 2 * w), bool)
        padded[: sites.shape[0], : sites.shape[1]] = sites
        return padded.reshape(h, 2, w, 2).any(axis=(1, 3))
    if sites.shape != (h, w):
        raise FormatError(
            f"{path}: output size {w}x{h} differs from the sensor's {sites.shape[1]}x{sites.shape[0]} "
            "(non-square pixels?); btfdome reads square-pixel Bayer raws only"
        )
    size = 2 * _DEMOSAIC_REACH_PX + 1
    return cv2.dilate(sites.view(np.uint8), np.ones((size, size), np.uint8)).astype(bool)


def decode_linear(path, *, white_balance=None, half_size=False, window=None, photo_size=None):
    """Decode a raw file to linear camera RGB.

    Parameters
    ----------
    path : str or Path
        A Bayer raw file (DNG, CR2, NEF, ...).
    white_balance : sequence of 3 or 4 floats, optional
        Calibrated multipliers (R, G, B[, G2]); LibRaw scales them so the
        smallest is 1. Default: none (all 1).
    half_size : bool
        One pixel per 2x2 block (greens averaged) instead of AHD demosaicing:
        half the resolution, about 3x faster, no interpolation.
    window : (x0, y0, x1, y1) or None
        Output pixels to decode (half-size pixels with `half_size`); None: all. Only a crop around the
        window is demosaiced (written as a DNG in memory, docs/imaging.md), and its pixels equal those of
        the whole photo's decoding bit for bit.
    photo_size : (width, height) or None
        Output pixels the whole photo must have (e.g. the size its camera was calibrated at); checked before
        the window.

    Returns
    -------
    RawImage
        `rgb` float32 (H, W, 3) (halved with `half_size`; the window's with `window`), `saturated` (H, W).

    Raises
    ------
    InputError
        The file does not exist, or `window` is not inside the photo.
    DataError
        The photo is not of `photo_size`.
    FormatError
        Truncated, unreadable or non-Bayer file (the message names the file).
    """
    path = _existing(path)
    camera, exposure_s, color_tags = _tiff_facts(path)
    wb = _white_balance_list(white_balance)
    try:
        with rawpy.imread(str(path)) as raw:
            _check_bayer(path, raw)
            h, w = raw.raw_image_visible.shape
            out_shape = ((h + 1) // 2, (w + 1) // 2) if half_size else (h, w)
            if photo_size is not None and tuple(photo_size) != out_shape[::-1]:
                raise DataError(
                    f"{path}: a photo of {out_shape[1]}x{out_shape[0]} pixels, but {photo_size[0]}x{photo_size[1]} "
                    "expected (the size its camera was calibrated at)"
                )
            if window is not None:
                _check_window(path, window, out_shape)
            box = _crop_box((h, w), window, half_size)
            sites = _saturated_sites(raw, box)
            black = tuple(float(b) for b in raw.black_level_per_channel)
            white = float(raw.white_level)
            if window is None:
                out = _postprocess(raw, wb, half_size)
            else:
                with rawpy.imread(io.BytesIO(_crop_dng(raw, box, color_tags))) as crop:
                    out = _postprocess(crop, wb, half_size)
    except (FormatError, InputError, DataError):
        raise
    except (rawpy.LibRawError, OSError, ValueError) as e:
        raise _open_error(path, e) from e
    saturated = _pixel_mask(path, sites, out.shape, half_size)
    # With white balance multipliers above 1 a channel can clip in the 16-bit output before its raw site does
    # (channel by channel: np.any over the short last axis takes 6 times as long).
    saturated |= (out[..., 0] >= _OUTPUT_MAX) | (out[..., 1] >= _OUTPUT_MAX) | (out[..., 2] >= _OUTPUT_MAX)
    if window is not None:
        step = 2 if half_size else 1
        oy, ox = box[0] // step, box[2] // step
        x0, y0, x1, y1 = (int(v) for v in window)
        out, saturated = out[y0 - oy : y1 - oy, x0 - ox : x1 - ox], saturated[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
    rgb = out.astype(np.float32) / np.float32(_OUTPUT_MAX)
    return RawImage(
        rgb=rgb,
        saturated=saturated,
        exposure_s=exposure_s,
        black_level=float(np.mean(black)),
        white_level=white,
        camera=camera or "unknown camera",
        black_level_per_channel=black,
        path=str(path),
    )
