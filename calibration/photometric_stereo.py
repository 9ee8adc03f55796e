"""Photometric stereo (Lambertian, or Oren-Nayar with a known roughness) and the matte-sphere check of the lights.

Frame: the camera frame with x to the right of the image, y up, z towards
the camera (so a light behind the camera has z > 0). Image coordinates are
(x = column, y = row) with (0, 0) the centre of the top-left pixel. The method
and the measured figures are in docs/calibration.md.
"""

import numpy as np

from btfcore.errors import DataError
from calibration.matte import PS_HIGH, PS_LOW, matte_shading
from calibration.mirror_sphere import sphere_normals

__all__ = [
    "photometric_stereo",
    "angular_error_deg",
    "matte_sphere_check",
]

#: Photometric stereo with a rough (Oren-Nayar) model: at most this many damped Gauss-Newton steps per pixel,
MATTE_ITERATIONS = 300
#: a pixel being done once its step is below this angle (radians) or its damping above this factor.
MATTE_STEP_TOL, MATTE_MAX_DAMPING = 1e-10, 1e8


def photometric_stereo(images, directions, mask, intensities=None, low=PS_LOW, high=PS_HIGH, roughness=0.0):
    """Photometric stereo: unit normals (H, W, 3) and albedo (H, W).

    images : (n, H, W) linear; directions : (n, 3) unit; mask : (H, W) bool;
    intensities : (n,) relative light intensities (default all 1). Per pixel
    the lights whose value lies in [low, high] are used in a least-squares fit
    (pixels grouped by which lights they use, so each group is one solve).
    Pixels with fewer than 3 usable lights get NaN. With `roughness` > 0 the
    surface is Oren-Nayar (`matte_shading`): the Lambertian fit is the start of
    a per-pixel damped Gauss-Newton fit of the normal's two angles, the albedo
    the least-squares one for each normal (`_refine_rough_normals`).
    """
    images, L, mask, usable = _ps_inputs(images, directions, mask, intensities, low, high)
    n_lights, h, w = images.shape
    values = images[:, mask].T
    ok = usable[:, mask].T
    g = np.full((len(values), 3), np.nan)
    codes = ok @ (1 << np.arange(n_lights, dtype=np.int64))
    for code in np.unique(codes):
        rows = np.flatnonzero(codes == code)
        lights = ok[rows[0]]
        if lights.sum() < 3:
            continue
        g[rows] = np.linalg.lstsq(L[lights], values[rows][:, lights].T, rcond=None)[0].T
    if roughness > 0:
        solved = np.isfinite(g[:, 0])
        n0 = g[solved] / np.linalg.norm(g[solved], axis=1, keepdims=True)
        n, albedo = _refine_rough_normals(n0, values[solved], ok[solved], L, roughness)
        g[solved] = n * albedo[:, None]
    return _ps_outputs(g, mask)


def _rough_fit(normals, values, usable, directions, roughness):
    """Residuals (P, n) of the best albedo per pixel for these normals, and that albedo (P,)."""
    f = matte_shading(normals, directions, roughness) * usable
    v = values * usable
    albedo = np.sum(f * v, axis=1) / np.maximum(np.sum(f * f, axis=1), 1e-300)
    return albedo[:, None] * f - v, albedo


def _tangent_basis(n):
    """Two unit vectors (P, 3) each, orthogonal to the unit normals n (P, 3) and to each other."""
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(n, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, np.cross(n, a)


def _rotate(n, a, b, step):
    m = n + step[:, :1] * a + step[:, 1:] * b
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def _refine_rough_normals(normals, values, usable, directions, roughness, h=1e-7):
    """Oren-Nayar photometric stereo per pixel from a start: normals (P, 3), albedo (P,).

    Levenberg-Marquardt on the normal's two tangent-plane angles (Jacobian by central differences of
    step `h`), the albedo eliminated in closed form (variable projection); a step is kept only where it
    lowers the pixel's squared residual. A pixel is done when its kept step is below `MATTE_STEP_TOL`
    or its damping exceeds `MATTE_MAX_DAMPING` (no step lowers the residual any more).
    """
    n = normals.copy()
    r, albedo = _rough_fit(n, values, usable, directions, roughness)
    cost = np.sum(r * r, axis=1)
    damping = np.full(len(n), 1e-3)
    active = np.arange(len(n))
    for _ in range(MATTE_ITERATIONS):
        if not len(active):
            break
        na, va, ua = n[active], values[active], usable[active]
        a, b = _tangent_basis(na)
        zero, step_h = np.zeros(len(active)), np.full(len(active), h)
        jac = np.stack(
            [
                (
                    _rough_fit(_rotate(na, a, b, np.column_stack(d)), va, ua, directions, roughness)[0]
                    - _rough_fit(_rotate(na, a, b, -np.column_stack(d)), va, ua, directions, roughness)[0]
                )
                / (2 * h)
                for d in ((step_h, zero), (zero, step_h))
            ],
            axis=-1,
        )
        jtj = np.einsum("pmi,pmj->pij", jac, jac)
        scale = np.trace(jtj, axis1=1, axis2=2) / 2.0 + 1e-300
        step = -np.linalg.solve(
            jtj + (damping[active] * scale)[:, None, None] * np.eye(2),
            np.einsum("pmi,pm->pi", jac, r[active])[..., None],
        )[..., 0]
        trial = _rotate(na, a, b, step)
        r_trial, albedo_trial = _rough_fit(trial, va, ua, directions, roughness)
        cost_trial = np.sum(r_trial * r_trial, axis=1)
        better = cost_trial < cost[active]
        kept = active[better]
        n[kept], r[kept], cost[kept], albedo[kept] = (
            trial[better],
            r_trial[better],
            cost_trial[better],
            albedo_trial[better],
        )
        damping[active] = np.where(better, damping[active] * 0.3, damping[active] * 10.0)
        done = (better & (np.linalg.norm(step, axis=1) < MATTE_STEP_TOL)) | (damping[active] > MATTE_MAX_DAMPING)
        active = active[~done]
    return n, albedo


def _ps_inputs(images, directions, mask, intensities, low, high):
    images = np.asarray(images, dtype=np.float64)
    L = np.asarray(directions, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if images.ndim != 3 or L.shape != (len(images), 3) or mask.shape != images.shape[1:]:
        raise DataError(
            f"photometric stereo needs images (n, H, W), directions (n, 3), mask (H, W); "
            f"got {images.shape}, {L.shape}, {mask.shape}"
        )
    usable = (images >= low) & (images <= high)
    if intensities is not None:
        images = images / np.asarray(intensities, dtype=np.float64)[:, None, None]
    return images, L, mask, usable


def _ps_outputs(g, mask):
    albedo = np.linalg.norm(g, axis=1)
    normals = np.full(mask.shape + (3,), np.nan)
    normals[mask] = g / albedo[:, None]
    out_albedo = np.full(mask.shape, np.nan)
    out_albedo[mask] = albedo
    return normals, out_albedo


def angular_error_deg(a, b):
    """Angle in degrees between unit vectors a and b (..., 3); NaN where either is NaN."""
    cos = np.sum(np.asarray(a, dtype=np.float64) * np.asarray(b, dtype=np.float64), axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def matte_sphere_check(images, directions, circle, mask, intensities=None, roughness=0.0):
    """How well the lights explain a matte sphere: photometric-stereo normals vs the sphere's own.

    images : (n, H, W) linear photos of a matte sphere, one per light; directions : (n, 3);
    circle, mask : the sphere's outline and (H, W) bool mask; intensities : (n,) or None;
    roughness : the sphere's Oren-Nayar roughness for the photometric stereo (0 = Lambertian).
    Returns {mean, median} angular error in degrees with `intensities`, and
    {equal_intensities_mean, equal_intensities_median} with all lights equal.
    """
    truth, visible = sphere_normals(circle, np.asarray(mask).shape)
    sel = visible & np.asarray(mask, dtype=bool)
    out = {}
    for key, inten in (("", intensities), ("equal_intensities_", None)):
        normals, _ = photometric_stereo(images, directions, sel, inten, roughness=roughness)
        err = angular_error_deg(normals, truth)[sel]
        out[key + "mean"], out[key + "median"] = float(np.nanmean(err)), float(np.nanmedian(err))
    return out
