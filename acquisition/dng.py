"""Raw Bayer mosaics as DNG files that LibRaw (rawpy) and Adobe tools read.

The file is a single uncompressed 16-bit CFA image in IFD 0 (DNG 1.4,
backward version 1.1), the layout of the simplest real DNGs. It carries what
a raw decoder needs to get linear values back: the CFA pattern, black (one
level, or one per site of the 2x2 pattern) and white level, a colour matrix
with its illuminant, the as-shot neutral and the exposure time. The tags are
listed in `docs/imaging.md`. The simulated cameras write their shots with
`write_dng`; `acquisition.raw` decodes a window of a photo through
`dng_bytes` of its crop.
"""

import io
from fractions import Fraction
from pathlib import Path

import numpy as np
import tifffile

from btfcore.errors import InputError
from btfcore.storage import atomic_output

__all__ = ["CFA_PATTERNS", "MIN_DNG_SIDE", "XYZ_TO_LINEAR_SRGB", "dng_bytes", "write_dng"]

#: Bayer layouts by name: colour of the 2x2 sites in row order (0 = red, 1 = green, 2 = blue).
CFA_PATTERNS = {
    "RGGB": (0, 1, 1, 2),
    "BGGR": (2, 1, 1, 0),
    "GRBG": (1, 0, 2, 1),
    "GBRG": (1, 2, 0, 1),
}

#: CIE XYZ (D65) to linear sRGB: the default ColorMatrix1, since the simulator's camera RGB is linear sRGB.
XYZ_TO_LINEAR_SRGB = np.array(
    [
        [3.2404542, -1.5371385, -0.4985314],
        [-0.9692660, 1.8760108, 0.0415560],
        [0.0556434, -0.2040259, 1.0572252],
    ]
)

# TIFF/DNG tag codes and field types (TIFF 6.0 and DNG 1.4 specifications).
_BYTE, _ASCII, _SHORT, _LONG, _RATIONAL, _SRATIONAL = 1, 2, 3, 4, 5, 10
_PHOTOMETRIC_CFA = 32803
_ILLUMINANT_D65 = 21
_MATRIX_DENOMINATOR = 1_000_000
_U32_MAX = 2**32 - 1
#: LibRaw refuses raw images narrower or lower than this (sites).
MIN_DNG_SIDE = 22


def _rational(value):
    """(numerator, denominator) of a positive float, both fitting in 32 bits."""
    max_den = max(1, min(_U32_MAX, int(_U32_MAX / max(value, 1.0))))
    f = Fraction(value).limit_denominator(max_den)
    return f.numerator, f.denominator


def _srationals(values):
    """Flat [n0, d0, n1, d1, ...] with a fixed denominator, for signed matrices."""
    out = []
    for v in np.asarray(values, dtype=np.float64).ravel():
        out += [int(round(v * _MATRIX_DENOMINATOR)), _MATRIX_DENOMINATOR]
    return out


def _black_levels(black_level):
    """Per-site black levels (4 ints, the 2x2 sites in row order) from one level or four."""
    levels = np.atleast_1d(np.asarray(black_level, dtype=np.float64))
    if levels.shape == (1,):
        levels = np.repeat(levels, 4)
    if levels.shape != (4,) or not np.all(np.isfinite(levels)):
        raise InputError(f"black level must be one number or four (the 2x2 sites), got {black_level}")
    return [int(v) for v in levels]


def _check(mosaic, cfa, black_level, white_level, exposure_s, color_matrix, as_shot_neutral):
    mosaic = np.asarray(mosaic)
    if mosaic.dtype != np.uint16 or mosaic.ndim != 2:
        raise InputError(f"a DNG wants a uint16 (H, W) mosaic, got {mosaic.dtype} {mosaic.shape}")
    if min(mosaic.shape) < MIN_DNG_SIDE:
        h, w = mosaic.shape  # reported as WxH, as --camera-size is written
        raise InputError(f"a DNG mosaic needs a width and height of at least {MIN_DNG_SIDE} pixels, got {w}x{h}")
    if cfa not in CFA_PATTERNS:
        raise InputError(f"unknown CFA pattern '{cfa}'; choose one of {', '.join(CFA_PATTERNS)}")
    black = _black_levels(black_level)
    if not (0 <= min(black) and max(black) < white_level <= 65535):
        raise InputError(f"need 0 <= black level < white level <= 65535, got {black_level} and {white_level}")
    if exposure_s is not None and not (np.isfinite(exposure_s) and 0 < exposure_s < 3600):
        raise InputError(f"exposure time must be between 0 and 3600 s, got {exposure_s}")
    matrix = XYZ_TO_LINEAR_SRGB if color_matrix is None else np.asarray(color_matrix, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise InputError(f"color_matrix must be a finite 3x3 matrix (XYZ to camera), got shape {matrix.shape}")
    neutral = np.ones(3) if as_shot_neutral is None else np.asarray(as_shot_neutral, dtype=np.float64)
    if neutral.shape != (3,) or not np.all((neutral > 0) & np.isfinite(neutral)):
        raise InputError("as_shot_neutral must be three positive numbers (camera RGB of a neutral)")
    return mosaic, black, matrix, neutral


def dng_bytes(
    mosaic,
    *,
    cfa="RGGB",
    black_level,
    white_level,
    exposure_s=None,
    camera="btfdome simulated camera",
    color_matrix=None,
    as_shot_neutral=None,
    make="btfdome",
    color_tags=(),
):
    """The DNG file of a Bayer mosaic, as bytes.

    Parameters
    ----------
    mosaic : uint16 (H, W)
        Raw sensor values in digital numbers, H and W at least 22 (LibRaw's smallest raw).
    cfa : str
        Colour of the top-left 2x2 sites, one of `CFA_PATTERNS`.
    black_level : int, or 4 ints
        Digital numbers of no light: one for all sites, or one per site of the top-left 2x2 (row order;
        BlackLevelRepeatDim 2x2).
    white_level : int
        Digital number of saturation.
    exposure_s : float or None
        Exposure time in seconds (stored as a rational, ExposureTime tag); None: no such tag.
    camera : str
        Model name (Model and UniqueCameraModel tags); `make` is the Make tag.
    color_matrix : (3, 3) or None
        ColorMatrix1, CIE XYZ (D65) to camera RGB; default `XYZ_TO_LINEAR_SRGB`.
    as_shot_neutral : (3,) or None
        Camera RGB of a neutral under the shot's light; default (1, 1, 1).
    color_tags : sequence of (code, TIFF type, count, value)
        Colour tags copied from another DNG as they are (ColorMatrix1, AnalogBalance, ...); they replace the
        tags `color_matrix` and `as_shot_neutral` would write.
    """
    mosaic, black, matrix, neutral = _check(
        mosaic, cfa, black_level, white_level, exposure_s, color_matrix, as_shot_neutral
    )
    neutral_rationals = []
    for v in neutral:
        neutral_rationals += list(_rational(float(v)))
    if len(set(black)) == 1:
        black_tags = [(50714, _LONG, 1, black[0], True)]
    else:
        black_tags = [(50713, _SHORT, 2, (2, 2), True), (50714, _LONG, 4, black, True)]  # BlackLevelRepeatDim
    exposure_tags = [] if exposure_s is None else [(33434, _RATIONAL, 1, _rational(float(exposure_s)), True)]
    tags = [
        (254, _LONG, 1, 0, True),  # NewSubFileType 0: the main (full resolution) image
        (271, _ASCII, None, make, True),
        (272, _ASCII, None, camera, True),
        (274, _SHORT, 1, 1, True),  # Orientation: as stored
        (33421, _SHORT, 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, _BYTE, 4, bytes(CFA_PATTERNS[cfa]), True),
        *exposure_tags,
        (50706, _BYTE, 4, bytes([1, 4, 0, 0]), True),  # DNGVersion 1.4
        (50707, _BYTE, 4, bytes([1, 1, 0, 0]), True),  # DNGBackwardVersion 1.1
        (50708, _ASCII, None, camera, True),
        *black_tags,
        (50717, _LONG, 1, int(white_level), True),
        (50721, _SRATIONAL, 9, _srationals(matrix), True),
        (50728, _RATIONAL, 3, neutral_rationals, True),
        (50778, _SHORT, 1, _ILLUMINANT_D65, True),  # CalibrationIlluminant1
    ]
    if color_tags:
        tags = [t for t in tags if t[0] not in (50721, 50728, 50778)]
        tags += [(code, dtype, count, value, True) for code, dtype, count, value in color_tags]
    buffer = io.BytesIO()
    with tifffile.TiffWriter(buffer) as writer:
        writer.write(
            np.ascontiguousarray(mosaic),
            photometric=_PHOTOMETRIC_CFA,
            compression=None,
            metadata=None,
            software=False,
            extratags=tags,
        )
    return buffer.getvalue()


def write_dng(path, mosaic, *, exposure_s, overwrite=False, **tags):
    """Write a simulated sensor's Bayer mosaic as a DNG file, atomically.

    Parameters
    ----------
    path : str or Path
        Output file; it appears only when complete (written under a hidden
        temporary name ``.NAME.partial-HOST-PID-XXXXXXXX`` in the same folder, then
        `os.replace`, by `btfcore.storage.atomic_output`). An existing
        file is replaced only with `overwrite`.
    mosaic : uint16 (H, W)
        Raw sensor values in digital numbers, H and W even (whole 2x2 cells) and at least 22.
    exposure_s : float
        Exposure time in seconds.
    **tags
        `cfa`, `black_level`, `white_level` (required), `camera`, `color_matrix`, `as_shot_neutral`, `make`
        as in `dng_bytes`.
    """
    shape = np.shape(mosaic)
    if len(shape) == 2 and (shape[0] % 2 or shape[1] % 2):
        raise InputError(f"a simulated sensor's mosaic needs an even height and width, got {shape}")
    data = dng_bytes(mosaic, exposure_s=exposure_s, **tags)
    with atomic_output(path, overwrite) as tmp:
        Path(tmp).write_bytes(data)
