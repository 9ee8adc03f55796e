"""The one reader of image files, by suffix: camera RAW (decoded linearly), OpenEXR, PNG, TIFF, JPEG, BMP.

Arrays are RGB (H, W, 3): float32 linear radiance for RAW and EXR, the stored integers otherwise;
`gray=True` gives float64 (H, W) in [0, 1] (integers scaled by their maximum), `linear=True` refuses
files that are not linear data (8-bit or display images), as measurements need.
"""

from pathlib import Path

import cv2
import numpy as np

from acquisition.raw import decode_linear
from btfcore.errors import FormatError, InputError
from btfcore.images import read_exr, read_png16

__all__ = ["RAW_SUFFIXES", "IMAGE_SUFFIXES", "LINEAR_SUFFIXES", "read_image", "image_files"]

#: Camera RAW files, decoded linearly (e.g. the dome's own shots from a capture session).
RAW_SUFFIXES = (".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".pef")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".exr") + RAW_SUFFIXES
#: Files that hold linear data: float OpenEXR and 16-bit PNG.
LINEAR_SUFFIXES = (".exr", ".png")
_INTEGER_MAX = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def read_image(path, *, gray=False, linear=False):
    """The image at `path` as RGB (H, W, 3) (see the module's note), or grey (H, W) with `gray`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if linear and suffix not in LINEAR_SUFFIXES:
        raise FormatError(f"{path}: unknown image type '{suffix}'; use .exr or .png")
    if suffix == ".exr":
        img = read_exr(path)
    elif linear:
        img = read_png16(path)
    elif suffix in RAW_SUFFIXES:
        img = decode_linear(path).rgb
    else:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FormatError(f"{path}: not a readable image")
        if img.ndim == 3:
            img = img[..., 2::-1] if img.shape[2] >= 3 else img[..., 0]
    if not gray:
        return img
    img = img.astype(np.float64) / _INTEGER_MAX.get(img.dtype, 1.0)
    return img.mean(axis=2) if img.ndim == 3 else img


def image_files(items):
    """The image files of `items` (files, or folders whose images are taken in name order)."""
    files = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and not f.name.startswith("."))
            if not found:
                raise InputError(f"{p}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not files:
        raise InputError("no images given")
    return files
