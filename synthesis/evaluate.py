"""Error measures: the paper's average ABRDF RMSE (Eq. 11) in linear radiance.

E = (1 / |P|) sum over texels p of sqrt( (1 / (3 n_v n_l)) sum over views v,
lights l and channels c of (rho(p, v, l, c) - rho_ref(p, v, l, c))^2 ),
the root-mean-square error of each texel's ABRDF, averaged over texels.
"""

import numpy as np

from acquisition.measurement import Region
from btfcore.directions import from_theta_phi
from btfcore.errors import DataError, InputError
from btfcore.progress import progress_bar
from synthesis.render import LUMA, render_flat

__all__ = [
    "abrdf_rmse",
    "blur_measure",
    "radial_log_spectrum",
    "radial_log_power",
    "spectrum_distance",
    "check_same_directions",
    "reference_offset",
    "DIRECTION_TOLERANCE_DEG",
]

#: Largest angle between corresponding directions of two BTFs that are compared.
DIRECTION_TOLERANCE_DEG = 0.01


def check_same_directions(a, b, what_a, what_b):
    """Raise `DataError` unless two BTF sources have the same view and light directions."""
    for kind in ("view", "light"):
        da, db = getattr(a, f"{kind}_dirs"), getattr(b, f"{kind}_dirs")
        if len(da) != len(db):
            raise DataError(
                f"{what_a} has {len(da)} {kind} directions but {what_b} has {len(db)}; "
                "compare BTFs of the same sampling"
            )
        cos = np.clip(np.sum(da * db, axis=1), -1.0, 1.0)
        worst = float(np.degrees(np.arccos(cos)).max())
        if worst > DIRECTION_TOLERANCE_DEG:
            raise DataError(
                f"{what_a} and {what_b} have different {kind} directions "
                f"(up to {worst:.3g} degrees apart); compare BTFs of the same sampling"
            )


def _origin(source):
    """Where a BTF source's texels come from: (the measurement's provenance or None, (x, y) of its texel
    (0, 0) there, that measurement's (H, W) or None). A measurement is its own origin; a compressed BTF
    records its source region, the source's provenance and (since the size was recorded) its size."""
    src = source.attrs.get("source_region")
    if src is None or (src[3], src[2]) != (source.height, source.width):
        return (source.provenance or None), (0, 0), (source.height, source.width)
    made = source.provenance
    size = made.get("source_size")
    return made.get("source_provenance") or None, (src[0], src[1]), None if size is None else tuple(size)


def reference_offset(result, reference):
    """(x, y) of `result`'s texel (0, 0) in `reference`: (0, 0) if equal in size, else the difference of
    their positions in the measurement both come from (`_origin`: the same provenance and size where both
    are known; a region of another measurement is not compared)."""
    if (result.height, result.width) == (reference.height, reference.width):
        return 0, 0
    names = f"{result.path.name} ({result.width}x{result.height} texels) and the reference {reference.path.name} "
    names += f"({reference.width}x{reference.height})"
    (made, (x, y), size), (ref_made, (rx, ry), ref_size) = _origin(result), _origin(reference)
    if (x, y, size) == (0, 0, (result.height, result.width)) and ref_size == (reference.height, reference.width):
        raise InputError(f"{names} do not cover the same texels")
    if (made and ref_made and made != ref_made) or (size and ref_size and size != ref_size):
        raise InputError(
            f"{names} come from different measurements; give the measurement {result.path.name} was compressed "
            f"from ({result.provenance.get('source', 'its provenance names it')}), or a reference of its size"
        )
    ox, oy = x - rx, y - ry
    if ox < 0 or oy < 0 or ox + result.width > reference.width or oy + result.height > reference.height:
        raise InputError(
            f"{names}: the reference does not hold the texels {x},{y},{result.width},{result.height} of the "
            "measurement the BTF was compressed from; give that measurement"
        )
    return ox, oy


def abrdf_rmse(result, reference, region=None, progress=True):
    """Average ABRDF RMSE of `result` against `reference` over `region` (of result's grid).

    Both are BTF sources (a measurement or a compressed BTF). Returns a dict:
    `abrdf_rmse`, `texels`, `reference_rms` (the same average of the
    reference's own ABRDF RMS, the signal), `relative` (their ratio), `region`.
    """
    check_same_directions(result, reference, result.path.name, reference.path.name)
    ox, oy = reference_offset(result, reference)
    region = region or Region.full(result.height, result.width)
    region.check_inside(result.height, result.width, f"{result.path.name}")
    err_sum = sig_sum = 0.0
    for t in progress_bar(result.tiles(region), desc="evaluate", enabled=progress, unit="tile"):
        rec = result.read_region(t).astype(np.float64)
        ref = reference.read_region(Region(t.x + ox, t.y + oy, t.w, t.h)).astype(np.float64)
        # The reference is measured data: NaN or inf there is damage. A result may overflow to inf (an exact
        # blend thrown off by noisy photos), which is an infinite error; NaN in it has no error to report.
        for source, bad in ((reference, ~np.isfinite(ref)), (result, np.isnan(rec))):
            if bad.any():
                raise DataError(
                    f"{source.path.name} holds {'NaN' if source is result else 'NaN or infinite'} "
                    f"radiance at texels x={t.x}..{t.x + t.w - 1}, y={t.y}..{t.y + t.h - 1}; fix the "
                    f"source data"
                )
        err_sum += float(np.sqrt(((rec - ref) ** 2).mean(axis=(0, 1, 4))).sum())
        sig_sum += float(np.sqrt((ref**2).mean(axis=(0, 1, 4))).sum())
    texels = region.w * region.h
    return {
        "abrdf_rmse": err_sum / texels,
        "texels": texels,
        "reference_rms": sig_sum / texels,
        "relative": err_sum / sig_sum if sig_sum > 0 else float("inf"),
        "region": region.as_list(),
    }


#: (view, light) directions as (theta, phi) degrees at which `blur_measure` compares renders.
BLUR_PAIRS = (((0, 0), (0, 0)), ((0, 0), (30, 15)), ((30, 15), (30, 195)))


def radial_log_spectrum(image):
    """Radially averaged log power spectrum of the luminance of (H, W, 3): one value per integer radius."""
    return radial_log_power(np.asarray(image, np.float64) @ LUMA.astype(np.float64))


def radial_log_power(plane):
    """log10 of the radially averaged power spectrum of `plane` (H, W), its mean removed: one value per
    integer radius 1 .. min(H, W) // 2 - 1 (frequency radius / min(H, W) cycles per texel)."""
    plane = np.asarray(plane, np.float64)
    plane = plane - plane.mean()
    power = np.abs(np.fft.fftshift(np.fft.fft2(plane))) ** 2
    h, w = plane.shape
    yy, xx = np.indices((h, w))
    r = np.hypot(yy - h // 2, xx - w // 2).astype(int)
    n = min(h, w) // 2
    sums = np.bincount(r.ravel(), power.ravel(), minlength=n)[1:n]
    counts = np.bincount(r.ravel(), minlength=n)[1:n]
    return np.log10(sums / counts + 1e-30)


def spectrum_distance(images, reference):
    """The blur measure's distance between images and a reference, both (H, W, c): the RMS over the c
    channels and the radii of the difference of their radially averaged log10 power spectra (decades)."""
    squares = [
        (radial_log_power(images[..., j]) - radial_log_power(reference[..., j])) ** 2 for j in range(images.shape[-1])
    ]
    return float(np.sqrt(np.mean(squares)))


def blur_measure(result, reference, pairs=BLUR_PAIRS):
    """RMS difference of the radial log power spectra of renders (decades), averaged over `pairs`.

    RMSE rewards blur; this does not: a blurred result loses power at high
    frequencies and scores worse. Both sources must cover the same texels.
    """
    check_same_directions(result, reference, result.path.name, reference.path.name)
    ox, oy = reference_offset(result, reference)
    scores = []
    for view, light in pairs:
        v, l = from_theta_phi(*view), from_theta_phi(*light)
        a = render_flat(result, v, l)
        b = render_flat(reference, v, l)[oy : oy + result.height, ox : ox + result.width]
        luma = LUMA.astype(np.float64)
        scores.append(spectrum_distance((a @ luma)[..., None], (b @ luma)[..., None]))
    return float(np.mean(scores))
