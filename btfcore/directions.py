"""Directions in the sample frame and the samplings of the Bonn Dome I.

Frame: unit vectors with z the surface normal, x along texel columns
(increasing column index) and y towards decreasing row index, so that a
texel image is the sample seen from above with row 0 at the +y edge.
Angles are in degrees: theta from the normal, phi from +x towards +y.
"""

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from btfcore.errors import InputError

__all__ = [
    "DOME1_RINGS",
    "DOME1_RADIUS_M",
    "Sampling",
    "DomeGeometry",
    "from_theta_phi",
    "to_theta_phi",
    "sampling",
    "sampling_names",
    "dome1_geometry",
    "parse_theta_phi",
    "parse_view_light",
]

#: Dome I rings: (theta in degrees, number of directions, azimuth offset in degrees).
DOME1_RINGS = (
    (0.0, 1, 0.0),
    (11.0, 6, 15.0),
    (23.5, 12, 0.0),
    (30.0, 12, 15.0),
    (37.5, 12, 0.0),
    (45.0, 18, 0.0),
    (52.5, 18, 7.5),
    (60.0, 24, 0.0),
    (67.5, 24, 7.5),
    (75.0, 24, 0.0),
)

#: Nominal distance from the sample centre to the cameras and flashes of Dome I, metres.
DOME1_RADIUS_M = 0.65

_UNIT_TOLERANCE = 1e-6
_WEIGHT_FLOOR = 1e-9


def from_theta_phi(theta_deg, phi_deg):
    """Unit vectors (..., 3) from polar angle theta and azimuth phi in degrees."""
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    p = np.radians(np.asarray(phi_deg, dtype=np.float64))
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


def to_theta_phi(directions):
    """(theta, phi) in degrees from vectors (..., 3); phi in [0, 360), 0 at the pole."""
    d = np.asarray(directions, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    theta = np.degrees(np.arccos(np.clip(d[..., 2], -1.0, 1.0)))
    phi = np.degrees(np.arctan2(d[..., 1], d[..., 0])) % 360.0
    phi = np.where(np.hypot(d[..., 0], d[..., 1]) < 1e-12, 0.0, phi)
    return theta, phi


def parse_theta_phi(text):
    """Parse 'THETA,PHI' (degrees) into a unit vector; raise `InputError` on bad text."""
    try:
        theta, phi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"'{text}' is not THETA,PHI in degrees (e.g. 45,90)") from None
    if not (0.0 <= theta <= 90.0) or not np.isfinite(phi):
        raise InputError(f"'{text}': theta must be between 0 and 90 degrees")
    return from_theta_phi(theta, phi)


def parse_view_light(text):
    """Parse 'THETA,PHI/THETA,PHI' (view/light, degrees) into (view (3,), light (3,)); `InputError` on bad text."""
    view, sep, light = text.partition("/")
    if not sep:
        raise InputError(f"'{text}' is not VIEW/LIGHT, each THETA,PHI in degrees (e.g. 30,90/0,0)")
    return parse_theta_phi(view), parse_theta_phi(light)


def _ring_directions(rings):
    thetas, phis = [], []
    for theta, count, offset in rings:
        for i in range(count):
            thetas.append(theta)
            phis.append((offset + 360.0 * i / count) % 360.0)
    return from_theta_phi(np.array(thetas), np.array(phis))


@dataclass(frozen=True)
class Sampling:
    """A named set of unit directions (n, 3) on the upper hemisphere."""

    name: str
    directions: np.ndarray = field(repr=False)

    def __post_init__(self):
        d = np.asarray(self.directions, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
            raise ValueError(f"sampling '{self.name}': directions must be (n, 3), got {d.shape}")
        if np.any(np.abs(np.linalg.norm(d, axis=1) - 1.0) > _UNIT_TOLERANCE):
            raise ValueError(f"sampling '{self.name}': directions must be unit vectors")
        d.setflags(write=False)
        object.__setattr__(self, "directions", d)

    @classmethod
    def from_directions(cls, name, directions):
        """A sampling of stored directions (n, 3), normalized to unit length first."""
        d = np.asarray(directions, dtype=np.float64)
        return cls(name, d / np.linalg.norm(d, axis=1, keepdims=True))

    def __len__(self):
        return len(self.directions)

    @property
    def theta_phi(self):
        """(theta, phi) arrays in degrees."""
        return to_theta_phi(self.directions)

    def nearest(self, directions):
        """Index (...) of the sampled direction with the smallest angle to each query (..., 3)."""
        q = np.asarray(directions, dtype=np.float64)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return np.argmax(q @ self.directions.T, axis=-1)

    @cached_property
    def _plane(self):
        return _disk_coordinates(self.directions)

    @cached_property
    def _triangulation(self):
        if len(self) < 3:
            return None
        from scipy.spatial import Delaunay, QhullError  # here: a fifth of a second that most commands skip

        try:
            return Delaunay(self._plane)
        except QhullError:  # collinear samplings (e.g. one ring arc) have no triangles
            return None

    def covers(self, directions, tolerance_deg=0.5):
        """Bool (...): inside the sampling's convex hull (disk projection) or within `tolerance_deg` of a sample."""
        q = np.asarray(directions, dtype=np.float64)
        shape = q.shape[:-1]
        q = q.reshape(-1, 3) / np.linalg.norm(q.reshape(-1, 3), axis=1, keepdims=True)
        near = np.degrees(np.arccos(np.clip(np.max(q @ self.directions.T, axis=1), -1, 1))) <= tolerance_deg
        tri = self._triangulation
        inside = tri.find_simplex(_disk_coordinates(q)) >= 0 if tri is not None else np.zeros(len(q), bool)
        return (near | inside).reshape(shape)

    def weights_at(self, direction):
        """`interpolation_weights` of one direction (3,), for callers that go one query at a time (a
        renderer's plugin): the same indices and weights, at a fraction of the cost inside the hull."""
        x, y, z = (float(c) for c in direction)
        tri = self._triangulation
        if tri is not None:
            r = math.degrees(math.atan2(math.hypot(x, y), z)) / 90.0
            phi = math.atan2(y, x)
            p = np.array([[r * math.cos(phi), r * math.sin(phi)]])
            s = int(tri.find_simplex(p)[0])
            if s >= 0:
                t = tri.transform[s]
                b = t[:2] @ (p[0] - t[2])
                return tri.simplices[s].astype(np.int64), np.clip([b[0], b[1], 1.0 - b[0] - b[1]], 0.0, None)
        idx, w = self.interpolation_weights(np.array([x, y, z]))
        return idx, w

    def interpolation_weights(self, directions):
        """Indices and weights (..., 3) that interpolate a function sampled here at the queries.

        Barycentric weights in the azimuthal-equidistant disk (theta as radius)
        inside the convex hull of the sampling; outside it, linear weights on
        the nearest hull edge. Weights are non-negative and sum to 1; unused
        slots have weight 0. A query equal to a sampled direction gets weight 1
        on it.
        """
        q = np.asarray(directions, dtype=np.float64)
        shape = q.shape[:-1]
        q = q.reshape(-1, 3)
        idx = np.zeros((len(q), 3), dtype=np.int64)
        w = np.zeros((len(q), 3), dtype=np.float64)
        tri = self._triangulation
        if tri is None:
            idx[:, 0] = self.nearest(q)
            w[:, 0] = 1.0
            return idx.reshape(shape + (3,)), w.reshape(shape + (3,))
        p = _disk_coordinates(q)
        simplex = tri.find_simplex(p)
        inside = simplex >= 0
        if np.any(inside):
            s = simplex[inside]
            t = tri.transform[s]
            b = np.einsum("nij,nj->ni", t[:, :2], p[inside] - t[:, 2])
            bary = np.column_stack([b, 1.0 - b.sum(axis=1)])
            idx[inside] = tri.simplices[s]
            w[inside] = np.clip(bary, 0.0, None)
        outside = ~inside
        if np.any(outside):
            ii, ww = _nearest_hull_edge(self._plane, tri.convex_hull, p[outside])
            idx[outside, :2] = ii
            w[outside, :2] = ww
        w[w < _WEIGHT_FLOOR] = 0.0
        w /= w.sum(axis=1, keepdims=True)
        return idx.reshape(shape + (3,)), w.reshape(shape + (3,))


def _disk_coordinates(directions):
    """Azimuthal-equidistant projection (n, 2): radius = theta / 90 degrees."""
    theta, phi = to_theta_phi(directions)
    r = theta / 90.0
    p = np.radians(phi)
    return np.column_stack([r * np.cos(p), r * np.sin(p)])


def _nearest_hull_edge(points, edges, queries):
    """For each query (m, 2), the hull edge (indices, linear weights) closest to it."""
    a = points[edges[:, 0]]
    ab = points[edges[:, 1]] - a
    rel = queries[:, None, :] - a[None]
    t = np.clip(np.einsum("mek,ek->me", rel, ab) / np.einsum("ek,ek->e", ab, ab), 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * ab[None], axis=-1)
    best = np.argmin(dist, axis=1)
    tb = t[np.arange(len(queries)), best]
    return edges[best], np.column_stack([1.0 - tb, tb])


def _dome1():
    return _ring_directions(DOME1_RINGS)


def _dome1_subset(rings_and_steps):
    """Directions of Dome I rings, keeping every `step`-th direction of each named ring."""
    d = _dome1()
    theta, _ = to_theta_phi(d)
    keep = []
    for ring_theta, step in rings_and_steps:
        members = np.flatnonzero(np.isclose(theta, ring_theta))
        keep.extend(members[::step])
    return d[np.array(keep)]


_SAMPLINGS = {
    "dome1": lambda: _dome1(),
    "dome1-13": lambda: _dome1_subset([(0.0, 1), (30.0, 1)]),
    "dome1-25": lambda: _dome1_subset([(0.0, 1), (30.0, 1), (60.0, 2)]),
    "dome1-37": lambda: _dome1_subset([(0.0, 1), (30.0, 1), (60.0, 1)]),
}

_SAMPLING_DOC = {
    "dome1": "the full Dome I sampling, 151 directions",
    "dome1-13": "the pole and the 12 directions at 30 degrees",
    "dome1-25": "dome1-13 plus every second direction of the 60-degree ring",
    "dome1-37": "dome1-13 plus the whole 60-degree ring",
}


def sampling_names():
    """Names accepted by `sampling`, with a one-line description each."""
    return dict(_SAMPLING_DOC)


def sampling(name):
    """The named sampling; raise `InputError` listing the valid names otherwise."""
    try:
        make = _SAMPLINGS[name]
    except KeyError:
        raise InputError(f"unknown sampling '{name}'; choose one of {', '.join(_SAMPLINGS)}") from None
    return Sampling(name, make())


@dataclass(frozen=True)
class DomeGeometry:
    """Physical layout for near-field work: positions (n, 3) in metres, sample centre at the origin."""

    radius_m: float
    camera_positions: np.ndarray = field(repr=False)
    light_positions: np.ndarray = field(repr=False)


def dome1_geometry(radius_m=DOME1_RADIUS_M):
    """Dome I: 151 cameras on the hemisphere, each with its flash as the light at the same place."""
    positions = radius_m * _dome1()
    return DomeGeometry(radius_m, positions, positions.copy())
