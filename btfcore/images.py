"""Reading and writing images: linear float OpenEXR and PNG (16-bit linear or 8-bit display).

Arrays are (rows, cols, 3) RGB; float images are float32 in linear radiance.
"""

from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from btfcore.errors import FormatError
from btfcore.storage import atomic_output

__all__ = ["read_exr", "write_exr", "read_png16", "write_png"]

_PNG16_MAX = 65535.0


def read_exr(path):
    """Read an RGB OpenEXR file as float32 (H, W, 3)."""
    path = Path(path)
    try:
        with OpenEXR.File(str(path)) as f:
            channels = f.channels()
            if "RGB" in channels:
                pixels = channels["RGB"].pixels
            elif "RGBA" in channels:
                pixels = channels["RGBA"].pixels[..., :3]
            elif all(c in channels for c in "RGB"):
                pixels = np.stack([channels[c].pixels for c in "RGB"], axis=-1)
            else:
                raise FormatError(f"{path}: EXR has channels {sorted(channels)}, need R, G and B")
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: not a readable OpenEXR file ({e})") from e
    return np.ascontiguousarray(pixels, dtype=np.float32)


def write_exr(path, image, overwrite=False, half=False):
    """Write float (H, W, 3) linear RGB as OpenEXR (float32, or half with `half`), atomically."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"write_exr wants (H, W, 3), got {image.shape}")
    pixels = np.ascontiguousarray(image, dtype=np.float16 if half else np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_output(path, overwrite) as tmp:
        with OpenEXR.File(header, {"RGB": pixels}) as f:
            f.write(str(tmp))


def read_png16(path):
    """Read a 16-bit linear RGB PNG as float32 (H, W, 3) in [0, 1]."""
    path = Path(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise FormatError(f"{path}: not a readable PNG file")
    if raw.dtype != np.uint16:
        raise FormatError(
            f"{path}: PNG is {raw.dtype.itemsize * 8}-bit; measurements need 16-bit linear PNG or float EXR"
        )
    if raw.ndim != 3 or raw.shape[2] not in (3, 4):
        raise FormatError(f"{path}: PNG must be RGB, got shape {raw.shape}")
    rgb = raw[..., 2::-1] if raw.shape[2] == 3 else raw[..., [2, 1, 0]]
    return rgb.astype(np.float32) / np.float32(_PNG16_MAX)


def write_png(path, image, overwrite=False):
    """Write RGB (H, W, 3) uint8 or uint16 as PNG, atomically."""
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16) or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"write_png wants uint8/uint16 (H, W, 3), got {image.dtype} {image.shape}")
    with atomic_output(path, overwrite) as tmp:
        ok, data = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
        if not ok:
            raise RuntimeError(f"PNG encoding failed for {path}")
        tmp.write_bytes(data.tobytes())
