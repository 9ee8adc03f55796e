"""Light calibration: directions from a mirror sphere, intensities from a matte sphere, positions.

Frame: the camera frame with x to the right of the image, y up, z towards
the camera (so a light behind the camera has z > 0). Image coordinates are
(x = column, y = row) with (0, 0) the centre of the top-left pixel.

The method and the measured figures are in docs/calibration.md.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from btfcore.errors import DataError

__all__ = [
    "Circle",
    "fit_sphere_mask",
    "sphere_normals",
    "highlight_position",
    "mirror_directions",
    "matte_shading",
    "matte_roughness",
    "photometric_stereo",
    "photometric_stereo_reference",
    "light_intensities",
    "angular_error_deg",
    "matte_sphere_check",
    "nearest_point_to_rays",
    "dome_light_directions",
]

#: Mask values at or above this fraction of the mask's maximum are inside the sphere.
MASK_LEVEL = 0.5
#: The highlight is the connected blob around the brightest pixel above this fraction of it.
HIGHLIGHT_LEVEL = 0.5
#: Smoothing (Gaussian sigma, px) before locating the brightest pixel, so one hot pixel cannot win.
HIGHLIGHT_SMOOTH_PX = 1.0
#: Default pixel range used by photometric stereo (8-bit scale): below is shadow, above is clipped.
PS_LOW, PS_HIGH = 10.0 / 255.0, 250.0 / 255.0
#: Pixels whose n.l is below this are left out of the intensity estimate (grazing light, shadow edge).
INTENSITY_MIN_COS = 0.3
#: Oren-Nayar roughness values (facet slope standard deviation, radians) tried when fitting a matte reference.
ROUGHNESS_GRID = np.round(np.arange(0.0, 1.00001, 0.01), 2)
#: Photometric stereo with a rough (Oren-Nayar) model: at most this many damped Gauss-Newton steps per pixel,
MATTE_ITERATIONS = 300
#: a pixel being done once its step is below this angle (radians) or its damping above this factor.
MATTE_STEP_TOL, MATTE_MAX_DAMPING = 1e-10, 1e8


@dataclass(frozen=True)
class Circle:
    """A sphere's outline in the image: centre (cx, cy) and radius r in pixels."""

    cx: float
    cy: float
    r: float


def fit_sphere_mask(mask):
    """Centre and radius of a sphere from its mask (H, W), binary or anti-aliased, any dtype.

    Uses the mask's zeroth and first moments with the mask values as area
    fractions, so an anti-aliased disc gives its centre and radius to a small
    fraction of a pixel. Raises `DataError` for an empty mask.
    """
    w = _mask_fraction(mask)
    # values near 0 are background noise in 8-bit masks; keep only a partial-coverage rim and the inside
    w = np.where(w >= 1.0 / 255.0, w, 0.0)
    area = w.sum()
    ys, xs = np.indices(w.shape)
    cx, cy = (w * xs).sum() / area, (w * ys).sum() / area
    if area < 10:
        raise DataError(f"the sphere mask covers {area:.0f} pixels; too small to fit a sphere")
    return Circle(float(cx), float(cy), float(np.sqrt(area / np.pi)))


def sphere_normals(circle, shape):
    """Unit normals (H, W, 3) of the visible hemisphere, orthographic view, and its mask (H, W) bool."""
    ys, xs = np.indices(shape, dtype=np.float64)
    nx, ny = (xs - circle.cx) / circle.r, -(ys - circle.cy) / circle.r
    nz2 = 1.0 - nx**2 - ny**2
    inside = nz2 > 0
    return np.stack([nx, ny, np.sqrt(np.clip(nz2, 0.0, 1.0))], axis=-1), inside


def highlight_position(image, mask):
    """Sub-pixel position (x, y) of the specular highlight on a mirror sphere.

    image : (H, W) or (H, W, 3) linear intensity; mask : (H, W) sphere mask.
    The blob of pixels above `HIGHLIGHT_LEVEL` of the (lightly smoothed)
    maximum that contains the maximum; its centroid weighted by the excess
    over that level, which also handles clipped highlights (a flat top).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3:
        img = img.mean(axis=2)
    inside = np.asarray(mask) if np.asarray(mask).dtype == bool else _mask_bool(mask)
    if img.shape != inside.shape:
        raise DataError(f"image size {img.shape[::-1]} differs from the sphere mask's {inside.shape[::-1]}")
    img = np.where(inside, img, 0.0)
    smooth = cv2.GaussianBlur(img, (0, 0), HIGHLIGHT_SMOOTH_PX)
    peak = np.unravel_index(np.argmax(smooth), smooth.shape)
    if not smooth[peak] > 0:
        raise DataError("no highlight on the sphere: the image is black inside the mask")
    level = HIGHLIGHT_LEVEL * img[inside].max()
    _, labels = cv2.connectedComponents((img > level).astype(np.uint8), connectivity=8)
    label = labels[peak] if labels[peak] else labels.flat[np.argmax(np.where(labels > 0, img, -1))]
    weight = np.where(labels == label, img - level, 0.0)
    ys, xs = np.indices(img.shape)
    return float((weight * xs).sum() / weight.sum()), float((weight * ys).sum() / weight.sum())


def _mask_fraction(mask):
    """The mask (H, W) as a fraction of its maximum (grey masks averaged over channels); DataError if empty."""
    m = np.asarray(mask, dtype=np.float64)
    if m.ndim == 3:
        m = m.mean(axis=2)
    top = m.max() if m.size else 0.0
    if not top > 0:
        raise DataError("the sphere mask is empty; it must be white where the sphere is")
    return m / top


def _mask_bool(mask):
    return _mask_fraction(mask) >= MASK_LEVEL


def _reflect(normals, views):
    """Mirror directions: the view vectors (n, 3) reflected about the normals (n, 3)."""
    return 2.0 * np.sum(normals * views, axis=-1, keepdims=True) * normals - views


def mirror_directions(highlights, circle, camera_matrix=None):
    """Light directions (n, 3), unit, from highlight positions (n, 2) on a mirror sphere.

    Orthographic (view vector (0, 0, 1) everywhere) unless `camera_matrix`
    (3, 3) is given: then the sphere's centre is placed on the ray through the
    outline's centre at the distance where its radius subtends `circle.r`,
    each highlight's ray is intersected with the sphere and the view vector
    points back along that ray. Distant lights are assumed in both cases.
    """
    h = np.atleast_2d(np.asarray(highlights, dtype=np.float64))
    if camera_matrix is None:
        nx, ny = (h[:, 0] - circle.cx) / circle.r, -(h[:, 1] - circle.cy) / circle.r
        n = np.stack([nx, ny, np.sqrt(np.clip(1.0 - nx**2 - ny**2, 0.0, 1.0))], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        views = np.broadcast_to([0.0, 0.0, 1.0], n.shape)
        return _reflect(n, views)
    k = np.asarray(camera_matrix, dtype=np.float64)
    fx, fy, px, py = k[0, 0], k[1, 1], k[0, 2], k[1, 2]

    def rays(x, y):
        d = np.stack([(x - px) / fx, -(y - py) / fy, -np.ones_like(x)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    # unit sphere radius; the distance follows from the apparent radius (half angle asin(1/D))
    half_angle = np.arctan(circle.r / np.sqrt(fx * fy))
    centre = rays(np.array(circle.cx), np.array(circle.cy)) / np.sin(half_angle)
    d = rays(h[:, 0], h[:, 1])
    b = d @ centre
    disc = np.clip(b**2 - (centre @ centre - 1.0), 0.0, None)
    points = (b - np.sqrt(disc))[:, None] * d
    n = points - centre
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = _reflect(n, -d)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def matte_shading(normals, directions, roughness=0.0):
    """Shading (..., n) of a matte surface of unit albedo x pi under unit lights, view (0, 0, 1).

    normals : (..., 3) unit; directions : (n, 3) unit; roughness : Oren-Nayar's sigma (radians), 0 =
    Lambertian. The Oren-Nayar (1994) qualitative model: (n.l)+ (A + B max(0, cos(phi_v - phi_l))
    sin(alpha) tan(beta)), written without angles as (n.l)+ (A + B max(0, l.v - (n.l)(n.v)) / max(n.l, n.v))
    (sin(alpha) sin(beta) = sin(theta_v) sin(theta_l), cos(beta) = max(n.l, n.v)). A rough matte
    surface looks flatter than a Lambertian one: brighter towards its outline when lit from the camera.
    """
    n = np.asarray(normals, dtype=np.float64)
    ls = np.asarray(directions, dtype=np.float64)
    nl = n @ ls.T
    lit = np.clip(nl, 0.0, None)
    s2 = float(roughness) ** 2
    if s2 == 0.0:
        return lit
    a, b = 1.0 - 0.5 * s2 / (s2 + 0.33), 0.45 * s2 / (s2 + 0.09)
    nv = n[..., 2:3]
    cross = np.clip(ls[:, 2] - nl * nv, 0.0, None) / np.maximum(np.maximum(nl, nv), 1e-9)
    return lit * (a + b * cross)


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


def photometric_stereo_reference(images, directions, mask, intensities=None, low=PS_LOW, high=PS_HIGH, roughness=0.0):
    """Plain per-pixel loop version of `photometric_stereo`, the reference its tests compare to: the
    Lambertian least squares, then for `roughness` > 0 scipy's least_squares over the normal's polar
    angles with the albedo as a third unknown."""
    images, L, mask, usable = _ps_inputs(images, directions, mask, intensities, low, high)
    g = np.full((int(mask.sum()), 3), np.nan)
    for k, (r, c) in enumerate(zip(*np.nonzero(mask))):
        lights = usable[:, r, c]
        if lights.sum() < 3:
            continue
        g[k] = np.linalg.lstsq(L[lights], images[lights, r, c], rcond=None)[0]
        if roughness > 0:
            n0 = g[k] / np.linalg.norm(g[k])

            def residual(p, values=images[lights, r, c], ls=L[lights]):
                n = np.array([np.sin(p[0]) * np.cos(p[1]), np.sin(p[0]) * np.sin(p[1]), np.cos(p[0])])
                return p[2] * matte_shading(n, ls, roughness) - values

            start = [np.arccos(np.clip(n0[2], -1, 1)), np.arctan2(n0[1], n0[0]), np.linalg.norm(g[k])]
            p = least_squares(residual, start, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
            g[k] = p[2] * np.array([np.sin(p[0]) * np.cos(p[1]), np.sin(p[0]) * np.sin(p[1]), np.cos(p[0])])
    return _ps_outputs(g, mask)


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


def _matte_inputs(images, directions, circle, mask, low, high, names):
    """Images (n, H, W), directions (n, 3) and the usable pixels (n, H, W) bool of a matte sphere per light:
    inside its outline (and `mask`), n.l >= `INTENSITY_MIN_COS` (grazing light and shadow edges left out)
    and the value in [low, high]. DataError naming the image (`names[j]`, default 'light j') if fewer than
    10 pixels are left, or if the sizes differ."""
    images = np.asarray(images, dtype=np.float64)
    ls = np.asarray(directions, dtype=np.float64)
    names = names or [f"light {j}" for j in range(len(images))]
    if images.ndim != 3 or ls.shape != (len(images), 3):
        raise DataError(f"matte sphere: need images (n, H, W) and directions (n, 3), got {images.shape}, {ls.shape}")
    normals, inside = sphere_normals(circle, images.shape[1:])
    if mask is not None:
        if np.shape(mask) != images.shape[1:]:
            raise DataError(
                f"the matte sphere images are {images.shape[2]}x{images.shape[1]} but its mask is "
                f"{np.shape(mask)[1]}x{np.shape(mask)[0]}"
            )
        inside &= np.asarray(mask, dtype=bool)
    lit = np.einsum("hwc,nc->nhw", normals, ls) >= INTENSITY_MIN_COS
    usable = inside & lit & (images >= low) & (images <= high)
    for j, count in enumerate(usable.sum(axis=(1, 2))):
        if count < 10:
            raise DataError(f"{names[j]}: fewer than 10 usable pixels on the matte sphere to measure its intensity")
    return images, ls, usable


def _value_over_shading(images, ls, usable, normals, roughness):
    """Per light, value / `matte_shading` over its usable pixels: a list of n arrays."""
    return [img[sel] / matte_shading(normals[sel], l[None], roughness)[:, 0] for img, l, sel in zip(images, ls, usable)]


def light_intensities(images, directions, circle, mask=None, low=PS_LOW, high=PS_HIGH, roughness=0.0, names=None):
    """Relative intensities (n,), mean 1, from a matte sphere lit by each light in turn.

    images : (n, H, W) linear; directions : (n, 3); circle : the sphere's outline; roughness : the
    sphere's Oren-Nayar roughness (0 = Lambertian; `matte_roughness` fits it); names : the images' names
    for error messages. Per light, the median over lit pixels of value / shading with the sphere's own
    normals: the albedo cancels between lights.
    """
    images, ls, usable = _matte_inputs(images, directions, circle, mask, low, high, names)
    normals = sphere_normals(circle, images.shape[1:])[0]
    out = np.array([np.median(r) for r in _value_over_shading(images, ls, usable, normals, roughness)])
    return out / out.mean()


def matte_roughness(images, directions, circle, mask=None, low=PS_LOW, high=PS_HIGH, grid=ROUGHNESS_GRID, names=None):
    """The Oren-Nayar roughness of a matte reference sphere that best explains its photos, from its own shape.

    images : (n, H, W) linear, one per light; directions : (n, 3); circle : the sphere's outline.
    For each roughness of `grid`, the log of value / shading over the pixels `light_intensities` uses,
    minus its median per light (the light's intensity); the roughness with the smallest RMS of that
    remainder (the sphere's normals are known, so this fits one number per sphere, as the intensities
    are fitted); names as for `light_intensities`. Returns (roughness, {roughness: RMS}).
    """
    images, ls, usable = _matte_inputs(images, directions, circle, mask, low, high, names)
    normals = sphere_normals(circle, images.shape[1:])[0]
    rms = {}
    for sigma in grid:
        logs = [np.log(r) for r in _value_over_shading(images, ls, usable, normals, sigma)]
        rest = np.concatenate([x - np.median(x) for x in logs])
        rms[float(sigma)] = float(np.sqrt(np.mean(rest**2)))
    return min(rms, key=rms.get), rms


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
