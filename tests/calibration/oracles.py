"""Test oracles: plain per-pixel versions of vectorized calibration kernels, which the tests compare to."""

import numpy as np
from scipy.optimize import least_squares

from calibration.matte import PS_HIGH, PS_LOW, matte_shading
from calibration.photometric_stereo import _ps_inputs, _ps_outputs

__all__ = ["photometric_stereo_reference"]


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
