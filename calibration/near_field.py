"""Near-field lights: a light's position from rays, and the directions from sample points to lights.

Positions in metres in the sample frame (`btfcore.directions`).
"""

import numpy as np

from btfcore.errors import DataError

__all__ = [
    "nearest_point_to_rays",
    "dome_light_directions",
]


def nearest_point_to_rays(origins, directions):
    """Least-squares intersection of rays: the point (3,) nearest to all, and each ray's distance (m,).

    origins, directions : (m, 3), m >= 2 rays not all parallel. Used to place
    a near-field light from its reflections in spheres at several positions.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    projectors = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    a = projectors.sum(axis=0)
    b = np.einsum("mij,mj->i", projectors, o)
    if len(o) < 2 or np.linalg.cond(a) > 1e12:
        raise DataError("the rays are parallel (or fewer than two); move the sphere between shots")
    point = np.linalg.solve(a, b)
    distances = np.linalg.norm(np.einsum("mij,mj->mi", projectors, point - o), axis=1)
    return point, distances


def dome_light_directions(light_positions, points):
    """Near-field light directions (..., n, 3), unit, from sample points (..., 3) to lights (n, 3).

    light_positions e.g. `btfcore.directions.dome1_geometry().light_positions` (metres, sample
    frame); points in the same frame and unit.
    """
    lights = np.asarray(light_positions, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    d = lights - p
    return d / np.linalg.norm(d, axis=-1, keepdims=True)
