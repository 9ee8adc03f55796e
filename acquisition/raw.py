"""Linear decoding of camera RAW files through LibRaw (rawpy), with saturation masks.

Values are linear in the light that reached the sensor: 0 at the black level,
1 at the white level, in the camera's own RGB (no colour conversion, no gamma,
no automatic brightness or maximum adjustment, white balance only when a
calibrated one is given). Only Bayer sensors (2x2 colour filter) are read.
`docs/imaging.md` shows the measurements behind each setting.
"""

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rawpy
import tifffile

from btfcore.errors import FormatError, InputError

__all__ = ["SATURATION_FRACTION", "RawImage", "decode_linear", "check_raw"]

#: A raw site counts as saturated from this fraction of the black-to-white range upwards: real
#: sensors clip a little below their nominal white level, and a false "saturated" only costs a sample.
SATURATION_FRACTION = 0.99
#: Full-size demosaicing (AHD) reads sites up to 2 pixels away, so saturation spreads that far.
_DEMOSAIC_REACH_PX = 2
_OUTPUT_MAX = 65535.0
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
    """(camera, exposure_s) from a TIFF-based raw (DNG, CR2, NEF, ...); raise FormatError if truncated.

    Returns (None, None) for raws that are not TIFF files (LibRaw still reads them).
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
    except FormatError:
        raise
    except (tifffile.TiffFileError, ValueError, OSError, IndexError, KeyError, TypeError):
        return None, None
    camera = model if model.lower().startswith(make.lower()) else f"{make} {model}".strip()
    if not camera and unique is not None:
        camera = str(unique.value).strip()
    seconds = None
    if isinstance(exposure, tuple) and len(exposure) == 2 and exposure[1]:
        seconds = exposure[0] / exposure[1]
    elif isinstance(exposure, (int, float)):
        seconds = float(exposure)
    return camera or None, (seconds if seconds and seconds > 0 else None)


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


def _saturated_sites(raw):
    """Bool (H, W) of visible raw sites at or above the saturation threshold."""
    image = raw.raw_image_visible
    black = np.asarray(raw.black_level_per_channel, dtype=np.float64)[raw.raw_colors_visible]
    threshold = black + SATURATION_FRACTION * (float(raw.white_level) - black)
    return image >= threshold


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


def decode_linear(path, *, white_balance=None, half_size=False):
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

    Returns
    -------
    RawImage
        `rgb` float32 (H, W, 3) (halved with `half_size`), `saturated` (H, W).

    Raises
    ------
    InputError
        The file does not exist.
    FormatError
        Truncated, unreadable or non-Bayer file (the message names the file).
    """
    path = _existing(path)
    camera, exposure_s = _tiff_facts(path)
    wb = _white_balance_list(white_balance)
    try:
        with rawpy.imread(str(path)) as raw:
            _check_bayer(path, raw)
            sites = _saturated_sites(raw)
            black = tuple(float(b) for b in raw.black_level_per_channel)
            white = float(raw.white_level)
            out = raw.postprocess(
                gamma=(1, 1),
                no_auto_bright=True,
                output_bps=16,
                use_camera_wb=False,
                use_auto_wb=False,
                user_wb=wb,
                output_color=rawpy.ColorSpace.raw,
                adjust_maximum_thr=0.0,
                user_flip=0,
                half_size=half_size,
                highlight_mode=rawpy.HighlightMode.Clip,
            )
    except FormatError:
        raise
    except (rawpy.LibRawError, OSError, ValueError) as e:
        raise _open_error(path, e) from e
    saturated = _pixel_mask(path, sites, out.shape, half_size)
    # With white balance multipliers above 1 a channel can clip in the 16-bit output before its raw site does.
    saturated |= np.any(out >= _OUTPUT_MAX, axis=2)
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
