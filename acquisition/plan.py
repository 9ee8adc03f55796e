"""Capture plans: which (view, light, exposure) shots to take, and in which order.

A plan is data (it is stored in `session.json`), built for a dome with a given
number of cameras and lights. Views are cameras, in the order of the plan's
view directions; lights likewise. The firing order minimizes light switching:
one light at a time, each exposure bracket once per light, all pending cameras
exposed together.
"""

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from btfcore.directions import sampling as named_sampling
from btfcore.directions import to_theta_phi
from btfcore.errors import FormatError, InputError

__all__ = [
    "Shot",
    "Trigger",
    "CapturePlan",
    "measurement_plan",
    "constraint_plan",
    "flatfield_plan",
    "bracket_exposures",
    "PLAN_KINDS",
    "DEFAULT_EXPOSURE_US",
    "BRACKET_STOPS",
    "DIRECTION_TOLERANCE_DEG",
]

PLAN_KINDS = ("measurement", "constraints", "flatfield")
#: Middle exposure of a bracket (1/30 s).
DEFAULT_EXPOSURE_US = 33_333
#: Spacing of bracket exposures in stops (factors of 2).
BRACKET_STOPS = 2
#: A requested direction must lie this close to one of the dome's cameras or lights.
DIRECTION_TOLERANCE_DEG = 1.0


@dataclass(frozen=True)
class Shot:
    """One photograph: plan view index, plan light index, bracket index, exposure in microseconds."""

    view: int
    light: int
    bracket: int
    exposure_us: int

    @property
    def key(self):
        return (self.view, self.light, self.bracket)


@dataclass(frozen=True)
class Trigger:
    """One firing of a light for one bracket exposure, with the plan views it serves."""

    light: int
    bracket: int
    exposure_us: int
    views: tuple


def bracket_exposures(n, middle_us=DEFAULT_EXPOSURE_US, stops=BRACKET_STOPS):
    """`n` exposure times in microseconds, `stops` apart and centred on `middle_us` (shortest first)."""
    if n < 1:
        raise InputError(f"--brackets must be at least 1, got {n}")
    factors = 2.0 ** (stops * (np.arange(n) - (n - 1) / 2))
    exposures = tuple(int(round(middle_us * f)) for f in factors)
    if exposures[0] < 1:
        raise InputError(
            f"--brackets {n} around {middle_us} us makes the shortest exposure {middle_us * factors[0]:.3g} "
            f"us (below 1 us); use fewer brackets or a longer --exposure-us"
        )
    return exposures


@dataclass(frozen=True)
class CapturePlan:
    """What to capture: view and light directions (n, 3), the dome indices of each, the
    exposures of a bracket, and which (view, light) pairs (all of them when `pairs` is None)."""

    kind: str
    sampling: str
    view_dirs: tuple
    light_dirs: tuple
    cameras: tuple
    lights: tuple
    exposures_us: tuple
    pairs: tuple = None

    def __post_init__(self):
        if self.kind not in PLAN_KINDS:
            raise InputError(f"unknown plan '{self.kind}'; choose one of {', '.join(PLAN_KINDS)}")

    def wanted(self, view, light):
        return self.pairs is None or (view, light) in self.pairs

    def triggers(self):
        """Firings in capture order: by light, then bracket; each lists the views to expose."""
        out = []
        for li in range(len(self.lights)):
            views = tuple(v for v in range(len(self.cameras)) if self.wanted(v, li))
            if views:
                out.extend(Trigger(li, b, us, views) for b, us in enumerate(self.exposures_us))
        return out

    def shots(self):
        return [Shot(v, t.light, t.bracket, t.exposure_us) for t in self.triggers() for v in t.views]

    def as_dict(self):
        return {
            "kind": self.kind,
            "sampling": self.sampling,
            "view_dirs": [list(map(float, d)) for d in self.view_dirs],
            "light_dirs": [list(map(float, d)) for d in self.light_dirs],
            "cameras": list(self.cameras),
            "lights": list(self.lights),
            "exposures_us": list(self.exposures_us),
            "pairs": None if self.pairs is None else [list(p) for p in self.pairs],
        }

    @classmethod
    def from_dict(cls, d):
        try:
            return cls(
                d["kind"],
                d["sampling"],
                tuple(tuple(v) for v in d["view_dirs"]),
                tuple(tuple(v) for v in d["light_dirs"]),
                tuple(d["cameras"]),
                tuple(d["lights"]),
                tuple(d["exposures_us"]),
                None if d["pairs"] is None else tuple(tuple(p) for p in d["pairs"]),
            )
        except (KeyError, TypeError) as e:
            raise FormatError(f"the capture plan in session.json is incomplete ({e})") from None

    @property
    def plan_id(self):
        """A short fingerprint of the plan: two sessions of the same plan have the same id."""
        text = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self):
        pairs = "all pairs" if self.pairs is None else f"{len(self.pairs)} pairs"
        return (
            f"{self.kind} plan on {self.sampling}: {len(self.cameras)} views x {len(self.lights)} lights "
            f"({pairs}), {len(self.exposures_us)} exposure(s) {list(self.exposures_us)} us, "
            f"{len(self.shots())} shots"
        )


def _dome_indices(directions, dome_dirs, what):
    """Index of the dome camera (or light) at each direction; `InputError` when none is close."""
    dots = np.clip(np.asarray(directions) @ np.asarray(dome_dirs).T, -1, 1)
    nearest = dots.argmax(axis=1)
    off = np.degrees(np.arccos(dots[np.arange(len(nearest)), nearest]))
    bad = np.flatnonzero(off > DIRECTION_TOLERANCE_DEG)
    if bad.size:
        theta, phi = to_theta_phi(np.asarray(directions)[bad[0]])
        raise InputError(
            f"no dome {what} at theta {float(theta):.1f}, phi {float(phi):.1f} degrees "
            f"(nearest is {off[bad[0]]:.1f} degrees away)"
        )
    return tuple(int(i) for i in nearest)


def measurement_plan(sampling_name, dome_cameras, dome_lights, *, brackets=1, exposure_us=DEFAULT_EXPOSURE_US):
    """Every light with every camera of `sampling_name`; `dome_cameras`/`dome_lights` (n, 3) are the dome's."""
    s = named_sampling(sampling_name)
    return CapturePlan(
        "measurement",
        s.name,
        tuple(map(tuple, s.directions)),
        tuple(map(tuple, s.directions)),
        _dome_indices(s.directions, dome_cameras, "camera"),
        _dome_indices(s.directions, dome_lights, "light"),
        bracket_exposures(brackets, exposure_us),
    )


def constraint_plan(pairs, dome_cameras, dome_lights, *, brackets=1, exposure_us=DEFAULT_EXPOSURE_US):
    """Given (view_dir, light_dir) pairs, or (view_dir, None) for all lights (a mean-colour image)."""
    views, lights, index_pairs = [], [], []
    all_lights = [tuple(d) for d in np.asarray(dome_lights, float)]
    for view, light in pairs:
        view = tuple(float(x) for x in view)
        if view not in views:
            views.append(view)
        chosen = all_lights if light is None else [tuple(float(x) for x in light)]
        for lt in chosen:
            if lt not in lights:
                lights.append(lt)
            index_pairs.append((views.index(view), lights.index(lt)))
    if not index_pairs:
        raise InputError("a constraint plan needs at least one view/light pair")
    return CapturePlan(
        "constraints",
        "pairs",
        tuple(views),
        tuple(lights),
        _dome_indices(views, dome_cameras, "camera"),
        _dome_indices(lights, dome_lights, "light"),
        bracket_exposures(brackets, exposure_us),
        tuple(sorted(set(index_pairs))),
    )


def flatfield_plan(sampling_name, dome_cameras, dome_lights, *, brackets=1, exposure_us=DEFAULT_EXPOSURE_US):
    """Every camera of `sampling_name` once, with the sampling's first light: for a uniform reference
    (light panel) in place of the sample, whose radiance does not depend on the dome's lights."""
    s = named_sampling(sampling_name)
    return CapturePlan(
        "flatfield",
        s.name,
        tuple(map(tuple, s.directions)),
        (tuple(s.directions[0]),),
        _dome_indices(s.directions, dome_cameras, "camera"),
        _dome_indices(s.directions[:1], dome_lights, "light"),
        bracket_exposures(brackets, exposure_us),
    )
