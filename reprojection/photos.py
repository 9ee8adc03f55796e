"""Constraint photographs of the whole large sample -> a constraint set at nominal directions.

For each photo (one RAW file, decoded linearly with its saturation mask):

1. Pose: the holder's ChArUco corners around the sample give the board pose
   with the calibrated intrinsics (`calibration.geometric.board_pose`), so the
   camera in the sample frame (`camera_from_board_pose`).
2. Rectify onto the large sample's texel grid (`reprojection.rectify`, area
   anti-aliased); invalid: outside the photo, saturated pixels.
3. Per texel p the actual view v(p) (towards the camera centre) and light l(p)
   (towards the point light, or the camera centre for a flash); the point
   light's inverse-square fall-off relative to the sample centre is divided
   out (the cosine stays: a measured ABRDF includes it).
4. Radiometry: a least-squares scale per colour channel makes the photo agree,
   over the region where the measured sample lies, with the sample BTF at the
   same actual directions.
5. Direction correction, first order: value_nominal(p) = value(p) *
   m(nominal) / m(v(p), l(p)), with m the sample's mean ABRDF (the mean over
   its texels of exp(U z) - eps), tabulated at the sampled directions and
   interpolated linearly in radiance (`Sampling.interpolation_weights`).
6. Validity: texels whose actual view or light is more than
   `max_deviation_deg` from the nominal one are invalid too. Self-occlusion
   is not modelled (the sample is a plane).

The set also stores v(p) and l(p) (`actual_view`, `actual_light`). With
`correction="exact"` the photo is written uncorrected (as "none") and the set's
provenance says correction "exact": synthesis then uses v(p), l(p) as the
constraint operator (per-texel rows of U, `synthesis.constraint_model`) instead
of correcting the photo. Method and figures: docs/reprojection.md.
"""

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquisition.measurement import Region
from acquisition.raw import decode_linear
from btfcore import __version__
from btfcore.directions import Sampling, to_theta_phi
from btfcore.errors import DataError, InputError
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path
from calibration import geometric
from calibration.calibfile import Calibration, load_calibration
from reprojection.geometry import camera_from_board_pose
from reprojection.rectify import light_directions, rectify, view_directions
from synthesis.btf import CompressedBTF, from_log
from synthesis.constraint_model import COVER_TOLERANCE_DEG, EXACT_CORRECTION
from synthesis.constraints import Constraint, ConstraintSet, write_constraint_set
from synthesis.placement import best_placement, check_placement, placement_scores, search_window

__all__ = [
    "CORRECTIONS",
    "FLASH",
    "MAX_DEVIATION_DEG",
    "MIN_SCALE_FRACTION",
    "SampleBTFModel",
    "PhotoResult",
    "rectify_photo",
    "rectify_photos",
]

#: "first-order": through the sample's mean ABRDF; "none": the photo's values as they are (for comparison);
#: "exact": the values as they are, the direction maps meant as synthesis's per-texel operator.
CORRECTIONS = ("first-order", "none", EXACT_CORRECTION)
#: Light position meaning "a flash at the camera's projection centre".
FLASH = "flash"
#: Texels whose actual view or light is further than this from the nominal one are invalid (degrees).
MAX_DEVIATION_DEG = 15.0
#: The radiometric scale needs at least this share of the sample's texels valid in the photo.
MIN_SCALE_FRACTION = 0.5
#: Radiance below this is taken as this in the placement check's logarithms (black texels, round-off).
_LOG_FLOOR = 1e-6
#: Texels per batch when evaluating the BTF at per-texel directions (bounds memory at (batch, 3, k)).
_BATCH = 16384

log = logging.getLogger(__name__)


class SampleBTFModel:
    """The measured sample's compressed BTF as a function of (view, light) per texel.

    Values between the sampled directions are interpolated linearly in
    radiance with the samplings' barycentric weights (as the dome's own
    images would be).
    """

    def __init__(self, btf):
        self.btf = btf
        self.views = Sampling.from_directions("sample views", btf.view_dirs)
        self.lights = Sampling.from_directions("sample lights", btf.light_dirs)
        self.mean_abrdf = self._mean_abrdf()

    def _mean_abrdf(self):
        """(n_views, n_lights, 3) float64: mean over the sample's texels of exp(U z) - eps."""
        b = self.btf
        U = b.U.reshape(-1, b.components).astype(np.float64)
        total = np.zeros(len(U))
        for t in b.tiles():
            rows, cols = t.slices
            z = np.asarray(b.SV[:, rows, cols], np.float64).reshape(b.components, -1)
            total += (np.exp(U @ z) - b.eps).sum(axis=1)
        return (total / (b.height * b.width)).reshape(b.n_views, b.n_lights, 3)

    def covers(self, view, light):
        """Whether a nominal (view, light) lies within the sample's samplings."""
        return bool(self.views.covers(view, COVER_TOLERANCE_DEG) and self.lights.covers(light, COVER_TOLERANCE_DEG))

    def inside_fraction(self, views, lights):
        """Share of (..., 3) direction pairs inside both samplings' hulls (outside, interpolation extrapolates)."""
        inside = self.views.covers(views, COVER_TOLERANCE_DEG) & self.lights.covers(lights, COVER_TOLERANCE_DEG)
        return float(inside.mean())

    def _weights(self, views, lights):
        vi, vw = self.views.interpolation_weights(views)
        li, lw = self.lights.interpolation_weights(lights)
        return vi, vw, li, lw

    def mean_at(self, views, lights):
        """The mean ABRDF (..., 3) at per-texel directions (..., 3), interpolated linearly in radiance."""
        vi, vw, li, lw = self._weights(views, lights)
        table = self.mean_abrdf[vi[..., :, None], li[..., None, :]]  # (..., 3, 3, 3)
        return np.einsum("...a,...b,...abc->...c", vw, lw, table)

    def radiance_at(self, views, lights):
        """Radiance (H, W, 3) of every texel of the sample at its own directions `views`, `lights` (H, W, 3)."""
        b = self.btf
        z = np.asarray(b.SV[:], np.float64).reshape(b.components, -1).T
        vi, vw, li, lw = (a.reshape(-1, 3) for a in self._weights(views, lights))
        out = np.zeros((len(z), 3))
        U = b.U.astype(np.float64)
        for start in range(0, len(z), _BATCH):
            sl = slice(start, start + _BATCH)
            for a in range(3):
                for c in range(3):
                    w = vw[sl, a] * lw[sl, c]
                    rows_u = U[vi[sl, a], li[sl, c]]  # (n, 3, k)
                    value = from_log(np.einsum("nck,nk->nc", rows_u, z[sl]), b.eps)
                    out[sl] += w[:, None] * value
        return out.reshape(b.height, b.width, 3)


@dataclass(frozen=True)
class PhotoResult:
    """One rectified photo: `constraint` (a `Constraint` at the nominal directions), `facts` (dict) and
    `placement` (its `placement_scores` around the sample, which the set's check adds up)."""

    constraint: Constraint
    facts: dict
    placement: tuple = None


def _board(board):
    """A `BoardSpec` from one, or from anything with squares, square_mm, marker_mm and dictionary."""
    if isinstance(board, geometric.BoardSpec):
        return board
    return geometric.board_spec("charuco", board.squares, board.square_mm, board.marker_mm, board.dictionary)


def _angle_deg(a, b):
    """Angle (...) in degrees between unit vectors (..., 3) and (3,)."""
    return np.degrees(np.arccos(np.clip(a @ np.asarray(b, np.float64), -1.0, 1.0)))


def _describe(direction):
    theta, phi = to_theta_phi(np.asarray(direction))
    return f"{float(theta):.1f},{float(phi):.1f}"


def _scale(photo, predicted, valid):
    """Per-channel least-squares scale s (3,) minimizing |s photo - predicted|^2 over `valid` texels."""
    x, y = photo[valid].astype(np.float64), predicted[valid]
    den = np.sum(x * x, axis=0)
    if np.any(den <= 0):
        raise DataError("the photo is black where the sample lies; check the exposure and the light")
    return np.sum(x * y, axis=0) / den


def rectify_photo(
    path,
    nominal,
    camera_intrinsics,
    spec,
    grid,
    model,
    sample_region,
    *,
    light_position,
    correction="first-order",
    max_deviation_deg=MAX_DEVIATION_DEG,
):
    """Rectify one RAW photo (see the module docstring) into a `PhotoResult`.

    `nominal` = (view (3,), light (3,)) unit vectors; `camera_intrinsics` a `calibration.geometric.Intrinsics`;
    `spec` the holder's `BoardSpec`; `grid` the large sample's `TexelGrid`; `model` a `SampleBTFModel`;
    `sample_region` the `Region` of `grid` where the measured sample lies; `light_position` (3,) metres in the
    sample frame, or `FLASH`.
    """
    path = Path(path)
    view_n, light_n = (np.asarray(d, np.float64) for d in nominal)
    raw = decode_linear(path)
    size = (raw.rgb.shape[1], raw.rgb.shape[0])
    if size != tuple(camera_intrinsics.image_size):
        raise DataError(
            f"{path.name} is {size[0]}x{size[1]} pixels, but the camera was calibrated at "
            f"{camera_intrinsics.image_size[0]}x{camera_intrinsics.image_size[1]}"
        )
    try:
        R, t_mm, residual = geometric.board_pose(raw.rgb[..., ::-1], spec, camera_intrinsics)
    except DataError as e:
        raise DataError(f"{path.name}: no holder board found ({e})") from None
    camera = camera_from_board_pose(
        size,
        camera_intrinsics.camera_matrix,
        camera_intrinsics.distortion,
        R,
        np.asarray(t_mm) / 1000.0,
        (spec.squares[0] * spec.square_mm, spec.squares[1] * spec.square_mm),
    )
    rectified = rectify(raw.rgb, camera, grid, invalid=raw.saturated)
    views = view_directions(camera, grid)
    if isinstance(light_position, str):
        if light_position != FLASH:
            raise InputError(f"light position {light_position!r} is neither {FLASH!r} nor X,Y,Z metres")
        position = camera.centre
    else:
        position = np.asarray(light_position, np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)) or position[2] <= 0:
        raise InputError(f"{path.name}: the light must be above the sample plane (z > 0 m), got {position.tolist()}")
    lights = light_directions(grid, position_m=position)
    r2 = np.sum((position - grid.points(1)) ** 2, axis=-1)
    values = rectified.values.astype(np.float64) * (r2 / (position @ position))[..., None]
    dev_view, dev_light = _angle_deg(views, view_n), _angle_deg(lights, light_n)
    near = (dev_view <= max_deviation_deg) & (dev_light <= max_deviation_deg)
    valid = rectified.valid & near
    rows, cols = sample_region.slices
    region_valid = valid[rows, cols]
    if region_valid.mean() < MIN_SCALE_FRACTION:
        lost = ~rectified.valid[rows, cols]
        raise DataError(
            f"{path.name}: only {100 * region_valid.mean():.0f}% of the measured sample's texels are "
            f"usable (need {100 * MIN_SCALE_FRACTION:.0f}%) for the radiometric scale: "
            f"{100 * lost.mean():.0f}% saturated or outside the photo, "
            f"{100 * (~near[rows, cols] & ~lost).mean():.0f}% further than {max_deviation_deg:g} degrees "
            "from the nominal directions; check --sample-at, the exposure and the camera calibration"
        )
    predicted = model.radiance_at(views[rows, cols], lights[rows, cols])
    scale = _scale(values[rows, cols], predicted, region_valid)
    values *= scale
    placement = _placement_scores(values, valid, predicted, grid, sample_region)
    if correction == "first-order":
        gain = model.mean_at(view_n, light_n) / np.maximum(model.mean_at(views, lights), 1e-12)
        values *= gain
        corrected = f"first-order correction, gains {gain[valid].min():.3f} .. {gain[valid].max():.3f}"
    elif correction not in CORRECTIONS:
        raise InputError(f"unknown correction '{correction}'; choose one of {', '.join(CORRECTIONS)}")
    else:
        corrected = "uncorrected" + (
            " (synthesis uses each texel's directions)" if correction == EXACT_CORRECTION else ""
        )
    if isinstance(light_position, str):
        light = "a flash at the camera"
    else:
        light = f"a point light at {', '.join(f'{v:.3f}' for v in position)} m"
    log.info(
        "%s: camera at %s, %.0f mm from the sample's centre; %s; radiometric scale %s from %.0f%% of the measured "
        "sample's texels; invalid: %.1f%% saturated or outside the photo, %.1f%% further than %g degrees from "
        "the nominal; %s",
        path.name,
        _describe(camera.centre),
        1000 * float(np.linalg.norm(camera.centre)),
        light,
        " ".join(f"{v:.4g}" for v in scale),
        100 * region_valid.mean(),
        100 * (~rectified.valid).mean(),
        100 * (rectified.valid & ~near).mean(),
        max_deviation_deg,
        corrected,
    )
    image = np.where(valid[..., None], np.maximum(values, 0.0), 0.0).astype(np.float32)
    constraint = Constraint(
        "direction", view_n, image, light_n, valid, views.astype(np.float32), lights.astype(np.float32)
    )
    facts = {
        "photo": path.name,
        "nominal": f"{_describe(view_n)}/{_describe(light_n)}",
        "board_residual_px": residual,
        "camera_centre_m": camera.centre.tolist(),
        "camera_rotation": camera.R.tolist(),
        "camera_translation_m": camera.t.tolist(),
        "light_position_m": position.tolist(),
        "flash": isinstance(light_position, str),
        "scale": scale.tolist(),
        "correction": correction,
        "valid_fraction": float(valid.mean()),
        "saturated_or_outside_fraction": float((~rectified.valid).mean()),
        "view_deviation_deg": [float(dev_view.min()), float(dev_view.max())],
        "light_deviation_deg": [float(dev_light.min()), float(dev_light.max())],
        "inside_sampling_fraction": model.inside_fraction(views, lights),
        "placement_correlation": best_placement(placement, _window_at(grid, sample_region)[1])["at"],
    }
    return PhotoResult(constraint, facts, placement)


def _board_scale_warning(calibration, spec):
    """A warning (None if none) where the holder board `spec` has the layout of the board the camera was
    calibrated on (kind, squares, dictionary, marker to square ratio) but another square size: most likely
    the same board with a mistyped --square-mm, which rectifies every photo at another scale (the placement
    check misses it on strongly oriented texture: wood at 5/3 the size still correlates 0.64)."""
    known = ((calibration.document.get("camera") or {}).get("board")) or {}
    recorded = known.get("square_mm")
    if not recorded or abs(recorded / spec.square_mm - 1) <= 1e-6:
        return None
    same_layout = (
        known.get("kind") == spec.kind
        and list(known.get("squares") or []) == list(spec.squares)
        and known.get("dictionary") == spec.dictionary
        and (known.get("marker_mm") is None) == (spec.marker_mm is None)
        and (spec.marker_mm is None or abs(known["marker_mm"] / recorded - spec.marker_mm / spec.square_mm) < 1e-6)
    )
    if not same_layout:
        return None
    marker = "" if spec.marker_mm is None else f" --marker-mm {known['marker_mm']:g}"
    return (
        f"the holder board here has {spec.square_mm:g} mm squares, but {calibration.path.name}'s camera was "
        f"calibrated on a board of the same layout ({spec.squares[0]}x{spec.squares[1]} squares, "
        f"{spec.dictionary}) with {recorded:g} mm squares: if it is the same board, give --square-mm "
        f"{recorded:g}{marker} (another square size rectifies the photos at another scale)"
    )


def _window_at(grid, sample_region):
    """The placement search's window around the sample, (row slice, column slice) of `grid`, and the
    sample's (x, y) in it."""
    rows, cols = search_window(grid.shape, (sample_region.h, sample_region.w), (sample_region.x, sample_region.y))
    return (rows, cols), (sample_region.x - cols.start, sample_region.y - rows.start)


def _placement_scores(values, valid, predicted, grid, sample_region):
    """`placement_scores` of the sample's `predicted` radiance (h, w, 3) in the rectified photo `values`
    (H, W, 3) (valid (H, W)), in log radiance, within one sample size around `sample_region`: a wrong
    --sample-at, board or pitch rectifies another part of the photo onto the sample's texels (and the
    radiometric scale fitted there is wrong too)."""
    (rows, cols), _ = _window_at(grid, sample_region)
    log_of = lambda a: np.log(np.maximum(a, _LOG_FLOOR))
    return placement_scores(
        log_of(values[rows, cols]), np.repeat(valid[rows, cols, None], 3, axis=2), log_of(predicted)
    )


def _check_set_placement(scores, grid, sample_region, names):
    """`check_placement` of all the photos' `placement_scores` added up (their rows weighted by the
    sample's variance in them, as `btfdome enlarge` weighs a set's rows; a single glossy photo's low
    correlation does not decide)."""
    (rows, cols), at = _window_at(grid, sample_region)
    scores = [s for s in scores if s is not None]
    total = None if not scores else (sum(s[0] for s in scores), sum(s[1] for s in scores), scores[0][2])
    what = names[0] if len(names) == 1 else f"the {len(names)} rectified photos"
    return check_placement(
        best_placement(total, at),
        (sample_region.h, sample_region.w),
        (sample_region.x, sample_region.y),
        (cols.start, rows.start),
        what,
        "check --sample-at, the holder board (--squares, --square-mm) and the texel pitch",
    )


def rectify_photos(
    photo_paths,
    nominals,
    calibration,
    sample_btf_path,
    out_dir,
    *,
    grid,
    board,
    light_positions,
    sample_at,
    correction="first-order",
    max_deviation_deg=MAX_DEVIATION_DEG,
    overwrite=False,
    progress=True,
):
    """Rectify constraint photos into a constraint-set folder `out_dir`; returns a summary dict.

    Parameters
    ----------
    photo_paths : RAW files, one per constraint.
    nominals : [(view (3,), light (3,))] nominal unit vectors, one pair per photo.
    calibration : `Calibration` or path of calibration.json (needs the camera section).
    sample_btf_path : compressed BTF of the measured sample.
    grid : `TexelGrid` of the large sample (the constraint images' grid).
    board : the holder's `BoardSpec` (or a `SampleHolder`-like object with the same fields).
    light_positions : per photo a (3,) position in the sample frame (metres) or `FLASH`; one entry for all.
    sample_at : (x, y) texel column and row of the measured sample's top-left corner in `grid`.
    correction : one of `CORRECTIONS`.
    """
    start = time.perf_counter()
    photo_paths = [Path(p) for p in photo_paths]
    nominals = [tuple(np.asarray(d, np.float64) for d in pair) for pair in nominals]
    if not photo_paths:
        raise InputError("no photos given")
    if len(nominals) != len(photo_paths):
        raise InputError(
            f"{len(nominals)} nominal directions for {len(photo_paths)} photos; give one --nominal VIEW/LIGHT per photo"
        )
    light_positions = list(light_positions)
    if len(light_positions) == 1:
        light_positions *= len(photo_paths)
    if len(light_positions) != len(photo_paths):
        raise InputError(
            f"{len(light_positions)} light positions for {len(photo_paths)} photos; give one, or one per photo"
        )
    if correction not in CORRECTIONS:
        raise InputError(f"unknown correction '{correction}'; choose one of {', '.join(CORRECTIONS)}")
    if not 0 < max_deviation_deg <= 90:
        raise InputError(f"maximum deviation must be in (0, 90] degrees, got {max_deviation_deg}")
    check_output_path(out_dir, overwrite)
    if not isinstance(calibration, Calibration):
        calibration = load_calibration(calibration)
    if calibration.camera_matrix is None or calibration.image_size is None:
        raise InputError(
            f"{calibration.path} has no camera section; run 'btfdome calibrate camera' with photos "
            "of the board taken by the outside camera first"
        )
    intrinsics = geometric.Intrinsics(calibration.camera_matrix, calibration.distortion, calibration.image_size)
    spec = _board(board)
    board_warning = _board_scale_warning(calibration, spec)
    board_mm = (spec.squares[0] * spec.square_mm, spec.squares[1] * spec.square_mm)
    if grid.cols * grid.pitch_mm > board_mm[0] or grid.rows * grid.pitch_mm > board_mm[1]:
        raise InputError(
            f"a large sample of {grid.cols * grid.pitch_mm:g} x {grid.rows * grid.pitch_mm:g} mm does "
            f"not fit on a board of {board_mm[0]:g} x {board_mm[1]:g} mm; check the texels, pitch "
            "and board"
        )
    btf = CompressedBTF(sample_btf_path)
    region = Region(int(sample_at[0]), int(sample_at[1]), btf.width, btf.height)
    region.check_inside(grid.rows, grid.cols, "the large sample's texel grid")
    model = SampleBTFModel(btf)
    for i, (view, light) in enumerate(nominals):
        if not model.covers(view, light):
            raise InputError(
                f"photo {i + 1} ({photo_paths[i].name}): nominal {_describe(view)}/{_describe(light)} "
                f"is not covered by the sample BTF's directions; use a measured view and light"
            )
    facts, scores = [], []

    def constraints():
        # One photo's constraint at a time: the writer stores each before the next photo is rectified.
        for path, nominal, light in progress_bar(
            list(zip(photo_paths, nominals, light_positions)), desc="rectify", unit="photo", enabled=progress
        ):
            result = rectify_photo(
                path,
                nominal,
                intrinsics,
                spec,
                grid,
                model,
                region,
                light_position=light,
                correction=correction,
                max_deviation_deg=max_deviation_deg,
            )
            facts.append(result.facts)
            scores.append(result.placement)
            yield result.constraint
        provenance["placement"] = _check_set_placement(scores, grid, region, [f["photo"] for f in facts])

    provenance = {
        "stage": "rectify",
        "sample": str(btf.path),
        "calibration": str(calibration.path),
        "sample_at": [region.x, region.y],
        "texel_pitch_mm": grid.pitch_mm,
        "correction": correction,
        "max_deviation_deg": max_deviation_deg,
        "photos": facts,
        "btfdome_version": __version__,
    }
    write_constraint_set(out_dir, ConstraintSet(grid.shape, constraints(), provenance), overwrite=overwrite)
    return {
        "out": str(out_dir),
        "size": [grid.cols, grid.rows],
        "constraints": len(facts),
        "correction": correction,
        "photos": facts,
        "placement": provenance["placement"],
        "warnings": [w for w in (board_warning, provenance["placement"]["warning"]) if w],
        "seconds": time.perf_counter() - start,
    }
