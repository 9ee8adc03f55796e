"""The configuration of a `btfdome run`: a TOML file, checked key by key.

Every key is listed in `SCHEMA` with its type and whether it is required; an
unknown key (a typo) or a wrong type is a one-line `InputError` that names the
section and key. Paths are relative to the configuration file's folder.
`docs/run.md` documents the file with an example.
"""

import contextlib
import math
import tomllib
from pathlib import Path

from btfcore.directions import DOME1_RADIUS_M, parse_view_light, sampling
from btfcore.errors import InputError
from pipeline.dome_run import capture_params, holder_spec
from reprojection.assemble import SampleLayout
from reprojection.geometry import TexelGrid
from reprojection.photos import CORRECTIONS
from synthesis.constraint_model import COVER_TOLERANCE_DEG
from synthesis.enlarge import DEFAULT_BLEND_NOISE, EnlargeParams, check_geometry

__all__ = ["SCHEMA", "load_run_config", "check_run_config"]

_REQUIRED, _OPTIONAL = True, False
#: section -> key -> (type, required, default). Types: str, int, float, "path", "existing" (a path that must
#: exist), "existing paths", "pair", "lights" ([x, y, z] or "flash"), "strings"; a nested dict is a sub-section.
_BOARD = {
    "squares": ("pair", _REQUIRED, None),
    "square_mm": (float, _REQUIRED, None),
    "marker_mm": (float, _OPTIONAL, None),
    "dictionary": (str, _OPTIONAL, "DICT_4X4_1000"),
}
SCHEMA = {
    "dome": {
        "port": ("port", _REQUIRED, None),
        "drop_dir": ("path", _REQUIRED, None),
        "sampling": (str, _OPTIONAL, "dome1"),
        "brackets": (int, _OPTIONAL, 3),
        "exposure_us": (int, _OPTIONAL, 33333),
        "file_timeout_s": (float, _OPTIONAL, 20.0),
        "command_timeout_s": (float, _OPTIONAL, 0.5),
        "radius_mm": (float, _OPTIONAL, DOME1_RADIUS_M * 1000),
    },
    "flatfield": {"session": ("existing", _REQUIRED, None), "radiance": (float, _REQUIRED, None)},
    "holder": _BOARD,
    "sample": {"texels": ("pair", _REQUIRED, None), "pitch_mm": (float, _REQUIRED, None)},
    "constraints": {
        "photos": ("existing paths", _REQUIRED, None),
        "nominal": ("strings", _REQUIRED, None),
        "light_positions": ("lights", _REQUIRED, None),
        "calibration_photos": ("existing paths", _REQUIRED, None),
        "texels": ("pair", _REQUIRED, None),
        "sample_at": ("pair", _REQUIRED, None),
        "holder": _BOARD,
        "correction": (str, _OPTIONAL, "exact"),
    },
    "synthesis": {
        "components": (int, _OPTIONAL, 64),
        "stages": (str, _OPTIONAL, "full"),
        "blend_noise": ("number or auto", _OPTIONAL, DEFAULT_BLEND_NOISE),
        "seed": (int, _OPTIONAL, 0),
    },
    "evaluation": {"truth": ("existing", _OPTIONAL, None)},
    "checks": {"uncertain_calibration": (str, _OPTIONAL, "refuse")},
}
_OPTIONAL_SECTIONS = ("synthesis", "evaluation", "checks")
#: What a run does with a badly determined camera calibration (`calibration.geometric.quality_warnings`).
UNCERTAIN_CALIBRATION = ("refuse", "accept")


def _value(kind, value, where, base):
    bad = InputError(f"{where}: expected {kind if isinstance(kind, str) else kind.__name__}, got {value!r}")
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if kind == "number or auto":
        return value if value == "auto" else _value(float, value, where, base)
    if kind in (int, str):
        if isinstance(value, bool) or not isinstance(value, kind):
            raise bad
        return value
    if kind == "path":
        if not isinstance(value, str) or not value:
            raise bad
        return str((base / value).resolve()) if not Path(value).is_absolute() else value
    if kind == "port":  # a device path (relative to the configuration's folder) or a URL such as rfc2217://
        if not isinstance(value, str) or not value:
            raise bad
        return value if "://" in value else _value("path", value, where, base)
    if kind == "existing":
        path = _value("path", value, where, base)
        if not Path(path).exists():
            raise InputError(f"{where}: {path} does not exist")
        return path
    if kind in ("existing paths", "strings"):
        if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
            raise InputError(f"{where}: expected a non-empty list of strings")
        return [_value("existing", v, where, base) for v in value] if kind == "existing paths" else list(value)
    if kind == "pair":
        if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and v >= 0 for v in value)):
            raise InputError(f"{where}: expected [a, b], two whole numbers, got {value!r}")
        return list(value)
    if kind == "lights":
        if not (
            isinstance(value, list)
            and value
            and all(
                t == "flash" or (isinstance(t, list) and len(t) == 3 and all(isinstance(x, (int, float)) for x in t))
                for t in value
            )
        ):
            raise InputError(f'{where}: expected a list of [x, y, z] positions in metres or "flash"')
        return [t if t == "flash" else [float(x) for x in t] for t in value]
    raise AssertionError(kind)


def _section(schema, table, where, base):
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise InputError(f"{where}: unknown key '{unknown[0]}'; the keys are {', '.join(schema)}")
    out = {}
    for key, spec in schema.items():
        if isinstance(spec, dict):
            if key not in table:
                raise InputError(f"{where}: missing table [{where.strip('[]')}.{key}]")
            out[key] = _section(spec, table[key], f"[{where.strip('[]')}.{key}]", base)
            continue
        kind, required, default = spec
        if key in table:
            out[key] = _value(kind, table[key], f"{where} {key}", base)
        elif required:
            raise InputError(f"{where}: missing key '{key}'")
        else:
            out[key] = default
    return out


def check_run_config(document, base):
    """Validate a parsed TOML document; returns the normalized configuration (paths absolute)."""
    unknown = sorted(set(document) - set(SCHEMA))
    if unknown:
        raise InputError(f"unknown section [{unknown[0]}]; the sections are {', '.join(SCHEMA)}")
    config = {}
    for name, schema in SCHEMA.items():
        if name not in document and name in _OPTIONAL_SECTIONS:
            document = {**document, name: {}}
        if name not in document:
            raise InputError(f"missing section [{name}]")
        config[name] = _section(schema, document[name], f"[{name}]", Path(base))
    c = config["constraints"]
    if len(c["nominal"]) != len(c["photos"]) or len(c["light_positions"]) != len(c["photos"]):
        raise InputError(
            f"[constraints]: {len(c['photos'])} photos need as many nominal pairs and light positions "
            f"(got {len(c['nominal'])} and {len(c['light_positions'])})"
        )
    if config["checks"]["uncertain_calibration"] not in UNCERTAIN_CALIBRATION:
        raise InputError(
            f"[checks] uncertain_calibration = '{config['checks']['uncertain_calibration']}': choose one of "
            f"{', '.join(UNCERTAIN_CALIBRATION)}"
        )
    if c["correction"] not in CORRECTIONS:
        raise InputError(f"[constraints] correction = '{c['correction']}': choose one of {', '.join(CORRECTIONS)}")
    _check_values(config)
    return config


def _positive(where, value):
    if not (0 < value and math.isfinite(value)):
        raise InputError(f"{where} must be a positive number, got {value!r}")


@contextlib.contextmanager
def _where(place):
    """Prefix a stage's own one-line refusal with the place in the configuration it came from."""
    try:
        yield
    except InputError as e:
        raise InputError(f"{place}: {e}") from None


def _check_values(config):
    """What each stage would refuse, checked now by the stages' own parameter objects: a mistake must not
    surface after hours of capture."""
    with _where("[dome]"):
        capture_params(config["dome"])
    _positive("[dome] radius_mm", config["dome"]["radius_mm"])
    _positive("[flatfield] radiance", config["flatfield"]["radiance"])
    for where, board in (("[holder]", config["holder"]), ("[constraints.holder]", config["constraints"]["holder"])):
        with _where(where):
            holder_spec(board)
    sample, holder = config["sample"], config["holder"]
    (sw, sh), (cw, ch) = sample["texels"], config["constraints"]["texels"]
    with _where("[sample] texels, pitch_mm and [holder]"):
        columns, rows = holder["squares"]
        SampleLayout.on_board((sh, sw), sample["pitch_mm"], (rows, columns), holder["square_mm"])
    with _where("[constraints] texels"):
        TexelGrid(ch, cw, sample["pitch_mm"])
    with _where("[sample] texels and [constraints] texels, sample_at"):
        check_geometry((sh, sw), (ch, cw), tuple(config["constraints"]["sample_at"]), (ch, cw))
    _check_nominal(config["constraints"]["nominal"], config["dome"]["sampling"])
    s = config["synthesis"]
    _positive("[synthesis] components", s["components"])
    with _where("[synthesis]"):
        EnlargeParams(stages=s["stages"], blend_noise=s["blend_noise"], seed=s["seed"])


def _check_nominal(nominal, sampling_name):
    """Each nominal view/light must lie within the sampling the dome measures (rectify refuses it later)."""
    measured = sampling(sampling_name)
    for text in nominal:
        with _where("[constraints] nominal"):
            view, light = parse_view_light(text)
        for what, direction in (("view", view), ("light", light)):
            if not measured.covers(direction, COVER_TOLERANCE_DEG):
                raise InputError(
                    f"[constraints] nominal '{text}': its {what} lies outside the directions of [dome] sampling "
                    f"'{sampling_name}' (up to {measured.theta_phi[0].max():g} degrees from the normal), so the "
                    "measured sample cannot rectify it; use a measured view and light"
                )


def load_run_config(path):
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a configuration file (a TOML file: see docs/run.md)")
    if not path.is_file():
        raise InputError(f"{path}: no such configuration file")
    try:
        document = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid TOML ({e})") from None
    return check_run_config(document, path.parent)
