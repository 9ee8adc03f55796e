"""`calibration.json`: the schema-versioned file that carries every calibration result.

One JSON object with `format: btfdome.calibration`, `format_version: 1` and one
section per kind of calibration (`camera`, `extrinsics`, `color`, `lights`,
`flat_fields`). Each `btfdome calibrate ...` run replaces only its own section
and keeps the others, so one file collects camera, colour and lights. Writes go
through `atomic_output`: a crash never leaves a half-written file.
The layout is documented in docs/formats.md.
"""

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfcore import __version__
from btfcore.errors import FormatError, InputError
from btfcore.jsonable import jsonable
from btfcore.storage import atomic_output

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SECTIONS",
    "Calibration",
    "load_calibration",
    "read_calibration_json",
    "update_calibration",
]

FORMAT = "btfdome.calibration"
FORMAT_VERSION = 1
#: The sections a version-1 file may hold.
SECTIONS = ("camera", "extrinsics", "color", "lights", "flat_fields")


def read_calibration_json(path):
    """The validated JSON object of a calibration file; `FormatError` for any other file."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a calibration file; name a .json file")
    if not path.is_file():
        raise InputError(f"{path}: no such calibration file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(f"{path}: not a readable JSON file ({e}); give a calibration.json written by btfdome") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise FormatError(f"{path}: format is {found!r}, not {FORMAT!r}; give a calibration.json written by btfdome")
    version = doc.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise FormatError(f"{path}: format_version {version!r} is not valid; the file is damaged")
    if version > FORMAT_VERSION:
        raise FormatError(
            f"{path}: format_version {version} is newer than this btfdome reads ({FORMAT_VERSION}); update btfdome"
        )
    return doc


def update_calibration(path, section, content):
    """Write `content` (a dict) as `section` of the calibration file at `path`, keeping the other sections.

    A missing file is created; an existing one must be a calibration file of a
    version we read (else `FormatError`, and the file is left untouched).
    Returns the whole document as written.
    """
    if section not in SECTIONS:
        raise ValueError(f"unknown calibration section {section!r}; one of {', '.join(SECTIONS)}")
    path = Path(path)
    if path.exists():
        doc = read_calibration_json(path)
    else:
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION}
    doc["format_version"] = FORMAT_VERSION
    doc[section] = jsonable(content)
    doc.setdefault("software", {})[section] = f"btfdome {__version__}"
    text = json.dumps(doc, indent=1, allow_nan=False)
    with atomic_output(path, overwrite=True) as tmp:
        tmp.write_text(text + "\n")
    return doc


def _array(section, key, shape=None, path=None):
    """section[key] as a finite float64 array (of `shape` if given), None if absent; FormatError otherwise."""
    if section is None or section.get(key) is None:
        return None
    try:
        a = np.asarray(section[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: '{key}' is not an array of numbers; the file is damaged") from None
    if shape is not None and a.shape != shape:
        raise FormatError(f"{path}: '{key}' has shape {a.shape}, expected {shape}; the file is damaged")
    if not np.isfinite(a).all():
        raise FormatError(f"{path}: '{key}' holds NaN or infinite values; the file is damaged")
    return a


def _section(doc, name, path):
    """doc[name]: a dict, or None if absent; FormatError for anything else."""
    value = doc.get(name)
    if value is not None and not isinstance(value, dict):
        raise FormatError(f"{path}: section '{name}' is not an object; the file is damaged")
    return value


@dataclass(frozen=True)
class Calibration:
    """A loaded calibration file; absent sections give None (or empty containers).

    Attributes
    ----------
    image_size : (width, height) in pixels, or None.
    camera_matrix : (3, 3) float64 K in pixels, or None.
    distortion : (k,) OpenCV distortion coefficients (k1, k2, p1, p2, k3, ...), or None.
    extrinsics : {name: (R (3, 3), t (3,))}, world (board) -> camera, t in the board's unit (mm).
    color_matrix : (3, 3), (3, 4) or (3, 6) camera linear RGB -> linear Rec.709 RGB, or None.
    delta_e : (24,) CIEDE2000 of the chart patches after correction, or None.
    light_directions : (n, 3) unit vectors, or None; light_positions : (n, 3) or None;
    light_intensities : (n,) relative, or None.
    flat_fields : {name: path} references.
    document : the whole JSON object.
    """

    path: Path
    image_size: tuple | None
    camera_matrix: np.ndarray | None
    distortion: np.ndarray | None
    extrinsics: dict = field(repr=False)
    color_matrix: np.ndarray | None = field(repr=False)
    delta_e: np.ndarray | None = field(repr=False)
    light_directions: np.ndarray | None = field(repr=False)
    light_positions: np.ndarray | None = field(repr=False)
    light_intensities: np.ndarray | None = field(repr=False)
    flat_fields: dict = field(repr=False)
    document: dict = field(repr=False)


def load_calibration(path):
    """Read a calibration file into a `Calibration` with numpy arrays; `FormatError` if it is not one."""
    path = Path(path)
    doc = read_calibration_json(path)
    cam, color, lights = (_section(doc, name, path) for name in ("camera", "color", "lights"))
    extrinsics = {}
    for name, pose in (_section(doc, "extrinsics", path) or {}).items():
        if not isinstance(pose, dict):
            raise FormatError(f"{path}: extrinsics of '{name}' are not an object; the file is damaged")
        extrinsics[name] = (_array(pose, "R", (3, 3), path), _array(pose, "t", (3,), path))
    camera_matrix = _array(cam, "camera_matrix", (3, 3), path)
    if camera_matrix is not None and not (camera_matrix[0, 0] > 0 and camera_matrix[1, 1] > 0):
        raise FormatError(
            f"{path}: the camera matrix's focal lengths fx = {camera_matrix[0, 0]:g}, fy = "
            f"{camera_matrix[1, 1]:g} must be positive; the file is damaged"
        )
    image_size = cam.get("image_size") if cam else None
    if image_size is not None and not (
        isinstance(image_size, list)
        and len(image_size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in image_size)
    ):
        raise FormatError(f"{path}: camera 'image_size' must be [width, height] in pixels, got {image_size!r}")
    color_matrix = _array(color, "matrix", None, path)
    if color_matrix is not None and color_matrix.shape not in ((3, 3), (3, 4), (3, 6)):
        raise FormatError(f"{path}: colour 'matrix' has shape {color_matrix.shape}, expected (3, 3), (3, 4) or (3, 6)")
    directions = _array(lights, "directions", None, path)
    if directions is not None and (directions.ndim != 2 or directions.shape[1] != 3):
        raise FormatError(f"{path}: light 'directions' must be (n, 3), got {directions.shape}")
    return Calibration(
        path=path,
        image_size=tuple(image_size) if image_size else None,
        camera_matrix=camera_matrix,
        distortion=_array(cam, "distortion", None, path),
        extrinsics=extrinsics,
        color_matrix=color_matrix,
        delta_e=_array(color, "delta_e", None, path),
        light_directions=directions,
        light_positions=_array(lights, "positions", None, path),
        light_intensities=_array(lights, "intensities", None, path),
        flat_fields=dict(doc.get("flat_fields") or {}),
        document=doc,
    )
