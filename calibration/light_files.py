"""Light files that labs already have: Relight's `.lp` (read and write) and `.dome` JSON (read and write).

`.lp` (Relight `src/lp.cpp`, and the RTI tools before it): an optional first
line with the number of lights, then one line per light, `[FILE] x y z`,
fields separated by spaces or tabs; a file name may itself hold spaces (the
last three fields are the direction). Relight requires the count line and
accepts at most 1000 lights; we read files with or without it, and always
write it. Directions are as written (not normalized; Relight refuses a norm
below 1e-4, so do we), in the frame of the photos: x right, y up, z towards
the camera, which is our sample frame for a camera above the sample; a
direction with z < 0 (a light below the sample) is refused, naming its line.

`.dome` (Relight `src/dome.cpp`, `Dome::toJson`): a JSON object with
`label`, `notes`, `imageWidth` and `domeDiameter` (mm), `verticalOffset`,
`lightConfiguration` ("directional", "spherical" or "lights3d"),
`directions`, `positionsSphere` and `positions3d` (arrays of {"x", "y", "z"},
positions in mm) and `ledAdjust` (array of {"r", "g", "b"}).

Numbers are written as the shortest text that reads back to the same
float64 (Python's repr), so write -> read returns exactly what was written.
Every refusal is an `InputError` naming the file and the line.
"""

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfcore.errors import FormatError, InputError
from btfcore.storage import atomic_output

__all__ = ["LightFile", "read_lp", "write_lp", "read_dome", "write_dome", "read_light_file", "MIN_NORM", "MAX_LIGHTS"]

#: Relight refuses a direction shorter than this ("too close to the origin").
MIN_NORM = 1e-4
#: Why a light with z < 0 is refused (z points towards the camera above the sample).
BELOW = "z < 0: a light lies above the sample, z towards the camera"
#: Relight's upper bound on the count line.
MAX_LIGHTS = 1000
#: Relight's light configurations, in its order.
LIGHT_CONFIGURATIONS = ("directional", "spherical", "lights3d")
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_LIGHT_LINE = re.compile(rf"^(?:(?P<name>.*?)\s+)?(?P<x>{_NUMBER})\s+(?P<y>{_NUMBER})\s+(?P<z>{_NUMBER})\s*$")


@dataclass(frozen=True)
class LightFile:
    """Lights read from a file: `directions` (n, 3) float64 as written, `names` (n,) or None,
    `positions` (n, 3) mm or None (a `.dome` in the spherical or lights3d configuration), and for a
    `.dome` its other fields in `dome` (label, notes, imageWidth, ..., as read)."""

    path: Path
    directions: np.ndarray
    names: tuple = None
    positions: np.ndarray = None
    dome: dict = field(default_factory=dict)

    def unit_directions(self):
        """(n, 3) float64 directions scaled to unit length."""
        return self.directions / np.linalg.norm(self.directions, axis=1, keepdims=True)


def _error(path, line, text):
    return FormatError(f"{path}, line {line}: {text}")


def read_lp(path):
    """Read a Relight `.lp` file: optional count line, optional file names, spaces or tabs."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(
            f"{path}: not a text file ({e.reason} at byte {e.start}); expected a .lp light list"
        ) from None
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]
    if not lines:
        raise FormatError(f"{path}: the file is empty; a .lp file lists one light per line: [FILE] x y z")
    count = None
    first_no, first = lines[0]
    if len(first.split()) == 1:
        try:
            count = int(first)
        except ValueError:
            raise _error(
                path, first_no, f"expected the number of lights or a light 'FILE x y z', found {first.strip()!r}"
            ) from None
        if not 1 <= count <= MAX_LIGHTS:
            raise _error(path, first_no, f"the number of lights must be 1 to {MAX_LIGHTS}, found {count}")
        lines = lines[1:]
    directions, names = [], []
    for no, line in lines:
        found = _LIGHT_LINE.match(line)
        if not found:
            raise _error(path, no, f"expected '[FILE] x y z' (three numbers at the end), found {line.strip()!r}")
        d = [float(found.group(a)) for a in "xyz"]
        if not all(math.isfinite(v) for v in d) or math.hypot(*d) < MIN_NORM:
            raise _error(path, no, f"the direction {line.split()[-3:]} is not a direction (length below {MIN_NORM:g})")
        if d[2] < 0:
            raise _error(path, no, f"the direction {line.split()[-3:]} points below the sample plane ({BELOW})")
        directions.append(d)
        names.append(found.group("name"))
    if count is not None and count != len(directions):
        raise _error(path, first_no, f"the file says {count} lights but lists {len(directions)}")
    if not directions:
        raise _error(path, first_no, "no light follows the count line")
    named = [n is not None for n in names]
    if any(named) and not all(named):
        no = lines[named.index(not named[0])][0]
        raise _error(path, no, "some lights have a file name and some do not; give all or none")
    return LightFile(path, np.array(directions, np.float64), tuple(names) if all(named) else None)


def write_lp(path, directions, names=None, overwrite=False):
    """Write (n, 3) `directions` (and optional file `names`) as a `.lp` file with its count line."""
    directions = _checked_directions(directions, "directions")
    if names is not None:
        names = [str(n) for n in names]
        if len(names) != len(directions):
            raise InputError(f"{len(names)} file names for {len(directions)} lights")
        for n in names:
            if (
                not n.strip()
                or n != n.strip()
                or "\n" in n
                or "\r" in n
                or _LIGHT_LINE.match(n + " 1 1 1").group("name") != n
            ):
                raise InputError(
                    f"the file name {n!r} cannot be written to a .lp line (empty, or white space at an end)"
                )
    if len(directions) > MAX_LIGHTS:
        raise InputError(f"{len(directions)} lights; Relight reads at most {MAX_LIGHTS} from a .lp file")
    rows = [" ".join(repr(float(v)) for v in d) for d in directions]
    if names is not None:
        rows = [f"{n} {r}" for n, r in zip(names, rows)]
    text = f"{len(rows)}\n" + "".join(r + "\n" for r in rows)
    with atomic_output(path, overwrite) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return Path(path)


def _checked_directions(values, what):
    a = np.asarray(values, np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise InputError(f"{what} must be an (n, 3) array of directions, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(np.linalg.norm(a, axis=1) < MIN_NORM):
        raise InputError(f"{what} hold a NaN, an infinity or a zero-length direction")
    return a


def _json_line(text, index):
    return text.count("\n", 0, index) + 1


def _vectors(path, text, obj, key, names=("x", "y", "z")):
    """obj[key] as an (n, 3) array; a malformed element is named with the line where it starts."""
    values = obj.get(key, [])
    if not isinstance(values, list):
        raise FormatError(f"{path}: '{key}' must be an array of {{{', '.join(names)}}} objects")
    out = []
    for i, v in enumerate(values):
        ok = isinstance(v, dict) and all(
            isinstance(v.get(n), (int, float)) and not isinstance(v.get(n), bool) for n in names
        )
        if not ok:
            raise _error(
                path, _element_line(text, key, i), f"{key}[{i}] must be an object with numbers {', '.join(names)}"
            )
        out.append([float(v[n]) for n in names])
    return np.array(out, np.float64).reshape(-1, 3)


def _element_line(text, key, i):
    """Line where the i-th element of the top-level array `key` starts in the JSON text."""
    decoder, ws = json.JSONDecoder(), re.compile(r"[ \t\r\n]*")
    at = re.search(rf'"{re.escape(key)}"\s*:\s*\[', text)
    if not at:
        return 1
    pos = at.end()
    for _ in range(i):
        pos = ws.match(text, decoder.raw_decode(text, ws.match(text, pos).end())[1]).end() + 1  # past the comma
    return _json_line(text, ws.match(text, pos).end())


def read_dome(path):
    """Read a Relight `.dome` JSON file; positions per its lightConfiguration (None when directional)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise _error(path, e.lineno, f"not valid JSON ({e.msg}, column {e.colno})") from None
    if not isinstance(obj, dict):
        raise _error(path, 1, "a .dome file is a JSON object with 'directions', 'positionsSphere', ...")
    config = obj.get("lightConfiguration", "directional")
    if config not in LIGHT_CONFIGURATIONS:
        line = _json_line(text, max(0, text.find('"lightConfiguration"')))
        raise _error(path, line, f"lightConfiguration {config!r} is not one of {', '.join(LIGHT_CONFIGURATIONS)}")
    directions = _vectors(path, text, obj, "directions")
    spherical = _vectors(path, text, obj, "positionsSphere")
    lights3d = _vectors(path, text, obj, "positions3d")
    led = _vectors(path, text, obj, "ledAdjust", ("r", "g", "b"))
    if len(directions) == 0:
        raise _error(path, 1, "no 'directions': the dome lists no lights")
    for key, values in (("positionsSphere", spherical), ("positions3d", lights3d)):
        if len(values) not in (0, len(directions)):
            line = _json_line(text, max(0, text.find(f'"{key}"')))
            raise _error(path, line, f"{key} has {len(values)} entries for {len(directions)} directions")
    for i, d in enumerate(directions):
        if np.linalg.norm(d) < MIN_NORM:
            raise _error(path, _element_line(text, "directions", i), f"directions[{i}] has length below {MIN_NORM:g}")
        if d[2] < 0:
            raise _error(path, _element_line(text, "directions", i), f"directions[{i}] points below ({BELOW})")
    positions = {"spherical": spherical, "lights3d": lights3d}.get(config)
    dome = {
        "label": obj.get("label", ""),
        "notes": obj.get("notes", ""),
        "imageWidth": obj.get("imageWidth", 0),
        "domeDiameter": obj.get("domeDiameter", 0),
        "verticalOffset": obj.get("verticalOffset", 0),
        "lightConfiguration": config,
        "positionsSphere": spherical,
        "positions3d": lights3d,
        "ledAdjust": led,
    }
    return LightFile(path, directions, None, positions if positions is not None and len(positions) else None, dome)


def write_dome(path, directions, *, dome=None, overwrite=False):
    """Write a Relight `.dome` file: `directions` (n, 3) and the other fields of `dome` (as `read_dome` gives)."""
    directions = _checked_directions(directions, "directions")
    dome = dict(dome or {})
    vec = lambda a, names=("x", "y", "z"): [dict(zip(names, map(float, v))) for v in np.asarray(a).reshape(-1, 3)]
    obj = {
        "label": str(dome.get("label", "")),
        "notes": str(dome.get("notes", "")),
        "imageWidth": float(dome.get("imageWidth", 0)),
        "domeDiameter": float(dome.get("domeDiameter", 0)),
        "verticalOffset": float(dome.get("verticalOffset", 0)),
        "lightConfiguration": dome.get("lightConfiguration", "directional"),
        "directions": vec(directions),
        "positionsSphere": vec(dome.get("positionsSphere", np.zeros((0, 3)))),
        "positions3d": vec(dome.get("positions3d", np.zeros((0, 3)))),
        "ledAdjust": vec(dome.get("ledAdjust", np.zeros((0, 3))), ("r", "g", "b")),
    }
    if obj["lightConfiguration"] not in LIGHT_CONFIGURATIONS:
        raise InputError(f"lightConfiguration must be one of {', '.join(LIGHT_CONFIGURATIONS)}")
    with atomic_output(path, overwrite) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=4) + "\n", encoding="utf-8")
    return Path(path)


def read_light_file(path):
    """A `.lp` or `.dome` file by its suffix."""
    if Path(path).is_dir():
        raise InputError(f"{path} is a folder; give a Relight .lp or .dome light file")
    suffix = Path(path).suffix.lower()
    if suffix == ".lp":
        return read_lp(path)
    if suffix == ".dome":
        return read_dome(path)
    raise InputError(f"{path}: unknown light file type '{suffix}'; give a Relight .lp or .dome file")
