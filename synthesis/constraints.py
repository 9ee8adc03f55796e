"""Constraint sets: photographs of the whole large sample on its texel grid.

A constraint is either a `direction` image (radiance for one nominal view
and light) or a `mean` image (the mean over all lights at one view, the
paper's Eq. 10). A set is a folder (`format: btfdome.constraints`, version 1):

    constraints.json   {"format", "format_version", "size": [H, W],
                        "constraints": [{"kind", "view", "light" (direction only),
                                         "image", "mask" (optional)}], "provenance"}
    c00.exr ...        linear float RGB (H, W, 3) on the large sample's texel grid
    c00-mask.png ...   optional 8-bit validity masks (non-zero = valid)
    c00-view.exr ...   optional per-texel actual view and light directions (unit vectors as RGB = xyz)
    c00-light.exr ...  of a rectified photograph (keys "actual_view", "actual_light")

`extract_constraints` makes the ideal sets of the paper's experiments from a
full measurement of the large sample.

`windowed_constraint_set` reads a set for the tiled enlargement: every image,
mask and direction map is read once, one at a time, into a chunked zarr
scratch store, so that a window `image[rows, cols]` reads only its chunks and
memory does not grow with the set's size (docs/method.md, "Large outputs").
"""

import json
import logging
import shutil
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import zarr

from acquisition.measurement import check_radiance
from btfcore import __version__
from btfcore.directions import to_theta_phi
from btfcore.errors import DataError, FormatError, InputError
from btfcore.images import read_exr, write_exr
from btfcore.progress import progress_bar
from btfcore.storage import atomic_output, temporary_sibling

__all__ = [
    "Constraint",
    "ConstraintSet",
    "read_constraint_set",
    "windowed_constraint_set",
    "write_constraint_set",
    "extract_constraints",
    "CONSTRAINT_KINDS",
    "EXTRACT_KINDS",
]

CONSTRAINTS_FORMAT = "btfdome.constraints"
CONSTRAINTS_VERSION = 1
CONSTRAINT_KINDS = ("direction", "mean")
#: Ideal constraint sets of the paper's experiments.
EXTRACT_KINDS = ("top", "random10", "mean")
#: A direction within this angle of the normal counts as "top".
TOP_TOLERANCE_DEG = 0.5
RANDOM_PAIRS = 9
#: Optional per-texel direction maps of a constraint (`Constraint` fields and constraints.json keys).
_ACTUAL_KEYS = ("actual_view", "actual_light")
log = logging.getLogger(__name__)
#: Chunk side (texels) of the scratch store of `windowed_constraint_set`: a 544x544 window reads 9 to 16
#: chunks of 0.75 MB (float RGB).
SCRATCH_CHUNK = 256


@dataclass
class Constraint:
    """One constraint image (H, W, 3) float32 with its nominal directions and validity mask (H, W) bool;
    `actual_view`, `actual_light` (H, W, 3): the directions each texel really had in a photograph, if known.
    From `windowed_constraint_set` the arrays are zarr arrays: slice a window of them (numpy)."""

    kind: str
    view: np.ndarray
    image: np.ndarray = field(repr=False)
    light: np.ndarray = None
    mask: np.ndarray = field(default=None, repr=False)
    actual_view: np.ndarray = field(default=None, repr=False)
    actual_light: np.ndarray = field(default=None, repr=False)

    def describe(self):
        t, p = to_theta_phi(self.view)
        text = f"{self.kind} view {t:.1f},{p:.1f}"
        if self.light is not None:
            t, p = to_theta_phi(self.light)
            text += f" light {t:.1f},{p:.1f}"
        return text


@dataclass
class ConstraintSet:
    """Constraints on one texel grid of `size` (H, W)."""

    size: tuple
    constraints: list
    provenance: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.constraints)


def _direction(value, where):
    try:
        d = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        d = np.full(1, np.nan)
    if d.shape != (3,) or not np.isfinite(d).all() or not abs(np.linalg.norm(d) - 1.0) < 1e-4 or d[2] < 0:
        raise FormatError(f"{where}: must be a unit vector [x, y, z] with z >= 0, got {value!r}")
    return d


def read_constraint_set(folder, store=None):
    """Read and check a constraint-set folder; raise `InputError`/`FormatError` naming what is wrong.

    `store`: a new folder; every image, mask and direction map is then written there as a chunked zarr array
    as soon as it is read and checked, and the set holds those arrays (memory: one image while reading)."""
    folder = Path(folder)
    keep = (lambda name, a: a) if store is None else _scratch_array(zarr.open_group(str(store), mode="w-"))
    index = folder / "constraints.json"
    if not folder.exists():
        raise InputError(f"{folder}: no such file or folder")
    if not index.is_file():
        raise InputError(f"{folder} is not a constraint set (no constraints.json); make one with btfdome constraints")
    try:
        meta = json.loads(index.read_text())
    except json.JSONDecodeError as e:
        raise FormatError(f"{index}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(meta, dict) or meta.get("format") != CONSTRAINTS_FORMAT:
        raise FormatError(f"{index}: not a btfdome constraint set (format must be '{CONSTRAINTS_FORMAT}')")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > CONSTRAINTS_VERSION:
        raise FormatError(
            f"{index}: format version {version!r} is not one this btfdome reads "
            f"(up to {CONSTRAINTS_VERSION}); upgrade btfdome"
        )
    try:
        size = tuple(int(v) for v in meta["size"])
        entries = list(meta["constraints"])
    except (KeyError, TypeError, ValueError):
        raise FormatError(f"{index}: needs 'size' [H, W] and a 'constraints' list") from None
    if not entries:
        raise FormatError(f"{index}: the constraint list is empty")
    constraints = []
    for i, e in enumerate(entries):
        where = f"{index} constraint {i}"
        kind = e.get("kind") if isinstance(e, dict) else None
        if kind not in CONSTRAINT_KINDS:
            raise FormatError(f"{where}: kind {kind!r} is not one of {', '.join(CONSTRAINT_KINDS)}")
        view = _direction(e.get("view"), f"{where} view")
        light = _direction(e.get("light"), f"{where} light") if kind == "direction" else None
        image_path = folder / str(e.get("image", ""))
        if not image_path.is_file() or image_path.parent.resolve() != folder.resolve():
            raise InputError(f"{where}: image {e.get('image')!r} is not a file in {folder}")
        image = read_exr(image_path)
        if image.shape[:2] != size:
            raise DataError(
                f"{image_path} is {image.shape[1]}x{image.shape[0]} texels but the constraint set "
                f"is {size[1]}x{size[0]}; every constraint image must be on the set's grid"
            )
        check_radiance(image, str(image_path))
        image = keep(f"c{i}", image)
        mask = None
        if e.get("mask"):
            mask_path = folder / str(e["mask"])
            raw = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
            if raw is None or raw.shape != size:
                raise DataError(f"{where}: mask {e['mask']!r} is missing, unreadable or not {size[1]}x{size[0]}")
            mask = keep(f"c{i}-mask", raw > 0)
        actual = [keep(f"c{i}-{key}", _direction_map(folder, e, key, size, where)) for key in _ACTUAL_KEYS]
        constraints.append(Constraint(kind, view, image, light, mask, *actual))
    return ConstraintSet(size, constraints, meta.get("provenance", {}))


@contextmanager
def windowed_constraint_set(folder, beside):
    """The constraint set at `folder` read into a zarr scratch store (`read_constraint_set(folder, store)`) in a
    hidden folder beside the path `beside` (on the output's disk, not in memory: /tmp may be a RAM disk),
    removed when the context ends. The folder is a temporary sibling of `beside` (`temporary_sibling`): if
    the process is killed, the next atomic write of `beside` removes it as stale."""
    scratch = temporary_sibling(Path(beside).resolve())
    scratch.mkdir()
    try:
        yield read_constraint_set(folder, scratch / "set.zarr")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _scratch_array(group):
    """keep(name, a): `a` (H, W[, 3]) stored in `group` as `name`, chunked SCRATCH_CHUNK square; None stays None."""

    def keep(name, a):
        if a is None:
            return None
        chunks = (SCRATCH_CHUNK, SCRATCH_CHUNK) + a.shape[2:]
        return group.create_array(name, data=a, chunks=tuple(min(c, n) for c, n in zip(chunks, a.shape)))

    return keep


def _direction_map(folder, entry, key, size, where):
    """The optional per-texel direction map `key` of a constraint entry: (H, W, 3) unit vectors, or None."""
    if not entry.get(key):
        return None
    path = folder / str(entry[key])
    if not path.is_file() or path.parent.resolve() != folder.resolve():
        raise InputError(f"{where}: {key} {entry[key]!r} is not a file in {folder}")
    d = read_exr(path)
    norm = np.linalg.norm(d, axis=-1)
    if d.shape[:2] != size or not np.all(np.isfinite(d)) or np.any(np.abs(norm - 1) > 1e-3):
        raise DataError(f"{where}: {key} {entry[key]!r} must hold unit vectors on the {size[1]}x{size[0]} grid")
    return d


def write_constraint_set(folder, cset, overwrite=False):
    """Write a constraint set folder atomically. `cset.constraints` may be any iterable: it is consumed once,
    each constraint stored before the next is taken (a generator keeps one constraint in memory), and the
    provenance is written last (so the generator may still add to it)."""
    entries = []
    with atomic_output(folder, overwrite, remove_stale=True) as tmp:
        tmp.mkdir()
        for i, c in enumerate(cset.constraints):
            name = f"c{i:02d}.exr"
            write_exr(tmp / name, c.image)
            entry = {"kind": c.kind, "view": np.asarray(c.view).tolist(), "image": name}
            if c.light is not None:
                entry["light"] = np.asarray(c.light).tolist()
            if c.mask is not None:
                entry["mask"] = f"c{i:02d}-mask.png"
                cv2.imwrite(str(tmp / entry["mask"]), c.mask.astype(np.uint8) * 255)
            for key, suffix in zip(_ACTUAL_KEYS, ("view", "light")):
                if getattr(c, key) is not None:
                    entry[key] = f"c{i:02d}-{suffix}.exr"
                    write_exr(tmp / entry[key], getattr(c, key))
            entries.append(entry)
        meta = {
            "format": CONSTRAINTS_FORMAT,
            "format_version": CONSTRAINTS_VERSION,
            "size": list(cset.size),
            "constraints": entries,
            "provenance": cset.provenance,
        }
        (tmp / "constraints.json").write_text(json.dumps(meta, indent=1))


def _top_index(dirs, what, path):
    i = int(np.argmax(dirs[:, 2]))
    if np.degrees(np.arccos(min(1.0, dirs[i, 2]))) > TOP_TOLERANCE_DEG:
        raise DataError(f"{path} has no {what} direction at the pole (theta 0); top and mean constraints need one")
    return i


def extract_constraints(measurement, kind, seed=0, progress=True):
    """The paper's ideal constraint sets from a full measurement of the large sample.

    `top`: top view, top light. `random10`: top plus 9 random distinct
    (view, light) pairs. `mean`: the mean over all lights at the top view.
    """
    if kind not in EXTRACT_KINDS:
        raise InputError(f"unknown constraint kind '{kind}'; choose one of {', '.join(EXTRACT_KINDS)}")
    m = measurement
    tv = _top_index(m.view_dirs, "view", m.path)
    provenance = {
        "stage": "constraints",
        "kind": kind,
        "seed": seed,
        "source": str(m.path),
        "btfdome_version": __version__,
    }
    if kind == "mean":
        total = np.zeros((m.height, m.width, 3), np.float64)
        for l in progress_bar(range(m.n_lights), desc="mean image", enabled=progress, unit="light"):
            total += m.image(tv, l)
        c = Constraint("mean", m.view_dirs[tv], (total / m.n_lights).astype(np.float32))
        log.info("mean: the mean of %s's %d light images at its top view (view %d)", m.path.name, m.n_lights, tv)
        return ConstraintSet((m.height, m.width), [c], provenance)
    tl = _top_index(m.light_dirs, "light", m.path)
    pairs = [(tv, tl)]
    if kind == "random10":
        n_pairs = m.n_views * m.n_lights
        if n_pairs < RANDOM_PAIRS + 1:
            raise DataError(f"{m.path} has only {n_pairs} (view, light) pairs; random10 needs 10")
        rng = np.random.default_rng(seed)
        others = [p for p in rng.permutation(n_pairs) if p != tv * m.n_lights + tl][:RANDOM_PAIRS]
        pairs += [(int(p) // m.n_lights, int(p) % m.n_lights) for p in others]
        log.info(
            "random10: top (view %d, light %d), then %d of the other %d (view, light) pairs of %s drawn with "
            "seed %d: %s",
            tv,
            tl,
            RANDOM_PAIRS,
            n_pairs - 1,
            m.path.name,
            seed,
            ", ".join(f"view {v} light {l}" for v, l in pairs[1:]),
        )
    else:
        log.info("top: %s's view %d and light %d (the poles)", m.path.name, tv, tl)
    constraints = [
        Constraint("direction", m.view_dirs[v], np.asarray(m.image(v, l), np.float32), m.light_dirs[l])
        for v, l in pairs
    ]
    return ConstraintSet((m.height, m.width), constraints, provenance)
