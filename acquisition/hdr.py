"""Merging exposure brackets of linear RAW images into one high-dynamic-range radiance image.

Every unsaturated sample v_i of exposure t_i estimates the same radiance
x = v_i / t_i (v normalized: 0 = black, 1 = white level). The merge is the
weighted mean of those estimates, with either

- ``"noise"`` (default): inverse-variance weights under the sensor's noise
  model, var(v_i) = x t_i / F + (r / F)^2 with full well F and read noise r
  in electrons, evaluated at a first estimate of x (from the longest
  unsaturated exposure) so the weights do not follow the samples' own noise.
  With shot noise only this is sum(v_i) / sum(t_i), the maximum-likelihood
  estimate (Granados et al. 2010, "Optimal HDR reconstruction with linear
  digital cameras", CVPR; Hasinoff et al. 2010);
- ``"hat"``: Debevec and Malik's (1997) triangle weights t_i * min(v, 1 - v),
  which need no noise model.

Where a pixel is saturated in every exposure, the shortest one gives a lower
bound and the pixel is marked invalid.
"""

from dataclasses import replace

import numpy as np

from acquisition.raw import RawImage, decode_linear
from btfcore.errors import DataError, InputError
from btfcore.images import write_exr
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path

__all__ = ["WEIGHTINGS", "DEFAULT_FULL_WELL_E", "DEFAULT_READ_NOISE_E", "merge_brackets", "merge_to_exr"]

#: Valid `weighting` choices of `merge_brackets`.
WEIGHTINGS = ("noise", "hat")
#: Noise model used by the "noise" weighting unless a calibrated one is given: a typical APS-C
#: sensor at base ISO (only the ratio read_noise^2 / full_well changes the weights).
DEFAULT_FULL_WELL_E = 20000.0
DEFAULT_READ_NOISE_E = 3.0
#: Smallest hat weight, so that pixels dark in every exposure still get a (noisy) value.
_HAT_FLOOR = 1e-4


def _as_triples(images):
    """[(rgb float32 (H, W, 3), exposure_s, saturated bool (H, W))] from RawImages or triples."""
    if len(images) == 0:
        raise InputError("an HDR merge needs at least one image")
    triples = []
    for i, item in enumerate(images):
        if isinstance(item, RawImage):
            rgb, t, sat = item.rgb, item.exposure_s, item.saturated
            where = item.path or f"image {i}"
        else:
            rgb, t, sat = item
            where = f"image {i}"
        if t is None:
            raise InputError(f"{where}: exposure time unknown; give the exposure times explicitly")
        rgb = np.asarray(rgb, dtype=np.float32)
        sat = np.asarray(sat, dtype=bool)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or sat.shape != rgb.shape[:2]:
            raise InputError(f"{where}: need rgb (H, W, 3) and saturated (H, W), got {rgb.shape} and {sat.shape}")
        if triples and rgb.shape != triples[0][0].shape:
            raise InputError(f"{where}: size {rgb.shape[:2]} differs from the first image's {triples[0][0].shape[:2]}")
        if not (np.isfinite(t) and t > 0):
            raise DataError(f"{where}: exposure time must be positive, got {t}")
        if not np.all(np.isfinite(rgb)):
            raise DataError(f"{where}: image has NaN or infinite values")
        triples.append((rgb, float(t), sat))
    return triples


def merge_brackets(images, *, weighting="noise", full_well_e=DEFAULT_FULL_WELL_E, read_noise_e=DEFAULT_READ_NOISE_E):
    """Merge a bracket of linear images of one scene into radiance.

    Parameters
    ----------
    images : list of RawImage, or of (rgb (H, W, 3), exposure_s, saturated (H, W))
        The same view with different exposure times, values normalized to the
        white level (as `acquisition.raw.decode_linear` gives them).
    weighting : {"noise", "hat"}
        See the module docstring.
    full_well_e, read_noise_e : float
        Sensor noise model in electrons, for the "noise" weighting.

    Returns
    -------
    radiance : float32 (H, W, 3)
        Normalized value per second of exposure.
    valid : bool (H, W)
        False where every exposure is saturated (there `radiance` is a lower bound).
    """
    if weighting not in WEIGHTINGS:
        raise InputError(f"unknown weighting '{weighting}'; choose one of {', '.join(WEIGHTINGS)}")
    if not (full_well_e > 0 and read_noise_e >= 0):
        raise InputError(f"need full well > 0 and read noise >= 0 electrons, got {full_well_e}, {read_noise_e}")
    triples = _as_triples(images)
    order = np.argsort([t for _, t, _ in triples])
    shortest_rgb, shortest_t, _ = triples[order[0]]
    h, w = shortest_rgb.shape[:2]
    num = np.zeros((h, w, 3), np.float64)
    den = np.zeros((h, w, 3), np.float64)
    if weighting == "noise":
        # First estimate: the longest unsaturated exposure (longest = least relative noise).
        first = shortest_rgb / shortest_t
        for i in order[1:]:
            rgb, t, sat = triples[i]
            first = np.where(sat[..., None], first, rgb / t)
        first = np.clip(first, 0.0, None)
        read_var = read_noise_e**2 / full_well_e
    for rgb, t, sat in triples:
        ok = ~sat[..., None]
        if weighting == "noise":
            weight = t * t / (first * t + read_var + np.finfo(np.float32).tiny)
        else:
            weight = t * np.maximum(np.minimum(rgb, 1.0 - rgb), _HAT_FLOOR)
        weight = np.where(ok, weight, 0.0)
        num += weight * (rgb / t)
        den += weight
    valid = den[..., 0] > 0
    radiance = np.where(den > 0, num / np.where(den > 0, den, 1.0), shortest_rgb / shortest_t)
    return radiance.astype(np.float32), valid


def merge_to_exr(
    paths,
    out_path,
    *,
    overwrite=False,
    exposures_s=None,
    white_balance=None,
    half_size=False,
    weighting="noise",
    progress=True,
):
    """Decode a bracket of raw files, merge it and write linear float OpenEXR atomically.

    Parameters
    ----------
    paths : list of paths
        Raw files of one view, any order.
    out_path : path
        The `.exr` to write (radiance in normalized value per second).
    exposures_s : list of float, optional
        Exposure times in seconds, one per path; default: from the files' tags.
    white_balance, half_size :
        As in `acquisition.raw.decode_linear`.

    Returns
    -------
    dict
        ``out``, ``inputs``, ``exposures_s``, ``height``, ``width``,
        ``valid_fraction`` (share of pixels unsaturated in some exposure), ``camera``.
    """
    paths = list(paths)
    check_output_path(out_path, overwrite)
    if exposures_s is not None and len(exposures_s) != len(paths):
        raise InputError(f"got {len(exposures_s)} exposure times for {len(paths)} files; give one per file")
    decoded = [
        decode_linear(p, white_balance=white_balance, half_size=half_size)
        for p in progress_bar(paths, desc="decode raw", unit="file", enabled=progress)
    ]
    if exposures_s is not None:
        decoded = [replace(im, exposure_s=float(t)) for im, t in zip(decoded, exposures_s)]
    radiance, valid = merge_brackets(decoded, weighting=weighting)
    write_exr(out_path, radiance, overwrite=overwrite)
    return {
        "out": str(out_path),
        "inputs": len(paths),
        "exposures_s": [im.exposure_s for im in decoded],
        "height": int(radiance.shape[0]),
        "width": int(radiance.shape[1]),
        "valid_fraction": float(valid.mean()),
        "camera": decoded[0].camera,
    }
