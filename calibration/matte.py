"""The matte reference sphere: its Oren-Nayar shading, its roughness, and the lights' relative intensities.

Frame: the camera frame with x to the right of the image, y up, z towards
the camera (so a light behind the camera has z > 0). Image coordinates are
(x = column, y = row) with (0, 0) the centre of the top-left pixel. The method
and the measured figures are in docs/calibration.md.
"""

import numpy as np

from btfcore.errors import DataError
from calibration.mirror_sphere import sphere_normals

__all__ = [
    "PS_LOW",
    "PS_HIGH",
    "ROUGHNESS_GRID",
    "matte_shading",
    "matte_roughness",
    "light_intensities",
]

#: Default pixel range used by photometric stereo (8-bit scale): below is shadow, above is clipped.
PS_LOW, PS_HIGH = 10.0 / 255.0, 250.0 / 255.0
#: Pixels whose n.l is below this are left out of the intensity estimate (grazing light, shadow edge).
INTENSITY_MIN_COS = 0.3
#: Oren-Nayar roughness values (facet slope standard deviation, radians) tried when fitting a matte reference.
ROUGHNESS_GRID = np.round(np.arange(0.0, 1.00001, 0.01), 2)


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
