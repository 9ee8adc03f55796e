"""Assemble a capture session into a measurement: decode, merge brackets, rectify, flat-field.

For each (view, light) of the session's plan: the bracket's RAW files are
decoded linearly (`acquisition.raw`), merged into radiance per second
(`acquisition.hdr`), rectified onto the sample's texel grid with the view's
camera (intrinsics and board pose from `calibration.json`), and divided by the
camera's flat-field gain: the rectified image, per second, of a uniform
reference of known radiance (a light panel or integrating sphere in place of
the sample) captured by the same camera; then the colour matrix of the
calibration, if it has one (else the measurement stays in camera RGB). Images
are decoded and rectified on local threads, or as one task per image on a
dask.distributed cluster; a few images are in flight at a time.
"""

from dataclasses import dataclass

import numpy as np

from acquisition.hdr import merge_brackets
from acquisition.measurement import MeasurementWriter
from acquisition.raw import decode_linear
from acquisition.session import CaptureSession
from btfcore.errors import DataError, InputError
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path
from calibration.color import apply_color_matrix
from reprojection.geometry import TexelGrid, camera_from_board_pose
from reprojection.rectify import photo_window, rectify
from synthesis.distributed import ordered_results

__all__ = [
    "SampleLayout",
    "dome_cameras_from_calibration",
    "rectified_shot",
    "flat_field_gains",
    "assemble_session",
    "MAX_INVALID_FRACTION",
]

#: Texels saturated in every exposure (or outside a photo) beyond this fraction of an image are an error.
MAX_INVALID_FRACTION = 0.01
#: Rings of squares that stay free around the sample on the holder board (a ChArUco corner is found from the
#: markers on both sides of it, docs/run.md): the sample's texels lie inside them.
FREE_RINGS = 2
#: Gains below this fraction of a camera's median gain mark texels the flat field did not light.
_MIN_RELATIVE_GAIN = 0.05


@dataclass(frozen=True)
class SampleLayout:
    """Where the sample lies: its texel grid and the board of the holder around it (mm)."""

    grid: TexelGrid
    board_size_mm: tuple
    #: the board's square size (mm), checked against the one the camera poses were calibrated with
    square_mm: float = None

    def __post_init__(self):
        width, height = self.board_size_mm
        if not (width > 0 and height > 0):
            raise InputError(f"the holder's board must have a positive size, got {width:g} x {height:g} mm")
        sample_w, sample_h = self.grid.cols * self.grid.pitch_mm, self.grid.rows * self.grid.pitch_mm
        if sample_w > width or sample_h > height:
            raise InputError(
                f"a sample of {sample_w:g} x {sample_h:g} mm does not fit on a board "
                f"of {width:g} x {height:g} mm; check --texels, --pitch-mm and the board"
            )

    @classmethod
    def on_board(cls, texels, pitch_mm, squares, square_mm):
        """The layout of `texels` (rows, cols) of `pitch_mm` centred on a board of `squares` (rows, cols)
        of `square_mm`."""
        if not square_mm > 0:
            raise InputError(f"--square-mm must be positive, got {square_mm}")
        rows, cols = texels
        layout = cls(TexelGrid(rows, cols, pitch_mm), (squares[1] * square_mm, squares[0] * square_mm), square_mm)
        free_w, free_h = ((n - 2 * FREE_RINGS) * square_mm for n in (squares[1], squares[0]))
        if cols * pitch_mm > free_w or rows * pitch_mm > free_h:
            raise InputError(
                f"a sample of {cols * pitch_mm:g} x {rows * pitch_mm:g} mm covers the outer {FREE_RINGS} rings of "
                f"the board's {squares[1]}x{squares[0]} squares (inside them {max(free_w, 0):g} x "
                f"{max(free_h, 0):g} mm): the texels would show the holder around the sample; check --texels "
                "and --pitch-mm (the sample's own size), or the board"
            )
        return layout


def dome_cameras_from_calibration(calibration, camera_indices):
    """{dome camera index: (R, t_mm)}, the board pose in each camera, from a loaded calibration."""
    if calibration.camera_matrix is None:
        raise InputError(f"{calibration.path} has no camera section; run 'btfdome calibrate camera' first")
    cameras = {}
    for index in camera_indices:
        name = f"cam{index:03d}"
        if name not in calibration.extrinsics:
            raise InputError(
                f"{calibration.path} has no pose for camera {name}; run 'btfdome calibrate pose' "
                f"with a photo of every dome camera (--names {name} ...)"
            )
        cameras[index] = calibration.extrinsics[name]
    return cameras


def _camera(calibration, pose, layout):
    R_board, t_board_mm = pose
    return camera_from_board_pose(
        calibration.image_size,
        calibration.camera_matrix,
        calibration.distortion,
        R_board,
        np.asarray(t_board_mm) / 1000.0,
        layout.board_size_mm,
    )


def _shot_files(session, view, light):
    """([absolute RAW paths], [exposures in s]) of one (view, light)'s bracket."""
    entries = [session.entries[(view, light, b)] for b in range(len(session.plan.exposures_us))]
    return [str(session.folder / e["file"]) for e in entries], [e["exposure_us"] / 1e6 for e in entries]


def rectified_shot(files, exposures_s, camera, grid):
    """Decode a bracket, merge it and rectify it: `Rectified` on `grid`. A module-level task with small
    arguments, so it runs on local threads or on dask.distributed workers alike."""
    window = photo_window(camera, grid)
    raws = []
    for path, exposure in zip(files, exposures_s):
        # only the pixels the rectification reads are decoded and merged
        raw = decode_linear(path, window=window, photo_size=camera.size)
        raws.append((raw.rgb, exposure, raw.saturated))
    radiance, valid = merge_brackets(raws)
    return rectify(radiance, camera, grid, invalid=~valid, window=window)


def _rectified_all(session, calibration, layout, pairs, *, client, desc, progress):
    """Yield `Rectified` for every (view, light) in `pairs`, in order, on `client` or on local threads."""
    poses = dome_cameras_from_calibration(calibration, set(session.plan.cameras))
    cameras = {c: _camera(calibration, poses[c], layout) for c in set(session.plan.cameras)}
    items = [(*_shot_files(session, v, li), cameras[session.plan.cameras[v]], layout.grid) for v, li in pairs]
    results = ordered_results(rectified_shot, items, client=client)
    yield from progress_bar(results, total=len(items), desc=desc, unit="image", enabled=progress)


def _open_complete(folder, kind):
    session = CaptureSession.resume(folder, lock=False)
    if session.plan.kind != kind:
        raise InputError(
            f"{session.folder} holds a {session.plan.kind} plan where a {kind} session is needed "
            "(the sample's session first, the flat field's with --flat-session)"
        )
    missing = session.remaining()
    if missing:
        raise InputError(
            f"{session.folder} is missing {len(missing)} of {len(session.plan.shots())} shots; "
            "finish it with btfdome capture --resume"
        )
    return session


def flat_field_gains(session, calibration, layout, reference_radiance, *, client=None, progress=True):
    """{dome camera index: gain (rows, cols, 3)}: rectified value per second per unit radiance, averaged
    over the lights of the (complete, flatfield) `session`."""
    if not reference_radiance > 0:
        raise InputError(f"flat-field reference radiance must be positive, got {reference_radiance}")
    plan = session.plan
    pairs = [(v, li) for v in range(len(plan.cameras)) for li in range(len(plan.lights)) if plan.wanted(v, li)]
    sums, counts = {}, {}
    for (v, _), r in zip(
        pairs, _rectified_all(session, calibration, layout, pairs, client=client, desc="flat field", progress=progress)
    ):
        camera = plan.cameras[v]
        if not r.valid.all():
            raise DataError(
                f"the flat field of camera cam{camera:03d} does not cover the whole sample "
                "(saturated or outside the photo); shoot it with a shorter exposure"
            )
        sums[camera] = sums.get(camera, 0.0) + r.values
        counts[camera] = counts.get(camera, 0) + 1
    gains = {}
    for camera, total in sums.items():
        gain = total / counts[camera] / reference_radiance
        if np.any(gain <= _MIN_RELATIVE_GAIN * np.median(gain)):
            raise DataError(
                f"the flat field of camera cam{camera:03d} is dark in places; is the reference in place and lit?"
            )
        gains[camera] = gain.astype(np.float32)
    return gains


def _check_board_scale(calibration, layout, camera_indices):
    """The board of the layout must be the one the poses were calibrated with (their translations are in
    its units: another square size silently zooms the measurement)."""
    if layout.square_mm is None:
        return
    extrinsics = calibration.document.get("extrinsics") or {}
    for index in sorted(camera_indices):
        recorded = (extrinsics.get(f"cam{index:03d}") or {}).get("square_mm")
        if recorded is not None and abs(recorded / layout.square_mm - 1) > 1e-6:
            raise InputError(
                f"the board has {layout.square_mm:g} mm squares here, but the pose of cam{index:03d} in "
                f"{calibration.path.name} was calibrated with {recorded:g} mm squares; give the same --square-mm"
            )


def assemble_session(
    session_dir,
    calibration,
    layout,
    out,
    *,
    flat_session_dir,
    flat_radiance,
    client=None,
    overwrite=False,
    progress=True,
):
    """Write the measurement of a complete measurement session to `out`, flat-fielded with a complete
    flatfield session of a reference of `flat_radiance`; returns a summary dict. With a dask.distributed
    `client`, decoding and rectification run as one task per image on its workers (which must see the
    session folders at the same paths)."""
    check_output_path(out, overwrite)
    session = _open_complete(session_dir, "measurement")
    flat = _open_complete(flat_session_dir, "flatfield")
    plan = session.plan
    dome_cameras_from_calibration(calibration, set(plan.cameras))
    _check_board_scale(calibration, layout, set(plan.cameras))
    missing = sorted(set(plan.cameras) - set(flat.plan.cameras))
    if missing:
        raise InputError(f"the flat session has no shot of camera(s) {', '.join(f'cam{i:03d}' for i in missing)}")
    gains = flat_field_gains(flat, calibration, layout, flat_radiance, client=client, progress=progress)
    invalid_total = 0
    matrix = calibration.color_matrix
    writer = MeasurementWriter(
        out,
        np.array(plan.view_dirs),
        np.array(plan.light_dirs),
        layout.grid.shape,
        texel_pitch_mm=layout.grid.pitch_mm,
        overwrite=overwrite,
        color_space="camera-rgb" if matrix is None else "linear-rec709",
        provenance={
            "source": "btfdome assemble",
            "session": str(session.folder),
            "plan_id": plan.plan_id,
            "calibration": str(calibration.path),
        },
    )
    pairs = [(v, li) for v in range(len(plan.cameras)) for li in range(len(plan.lights))]
    with writer:
        for (v, li), r in zip(
            pairs,
            _rectified_all(session, calibration, layout, pairs, client=client, desc="assemble", progress=progress),
        ):
            invalid = int((~r.valid).sum())
            if invalid > MAX_INVALID_FRACTION * r.valid.size:
                raise DataError(
                    f"view {v} light {li}: {invalid} texels saturated in every exposure or outside the "
                    "photo; capture with more --brackets or check the calibration"
                )
            invalid_total += invalid
            values = r.values / gains[plan.cameras[v]]
            if matrix is not None:
                values = apply_color_matrix(matrix, values)
            writer.write_image(v, li, np.maximum(values, 0.0))
    return {
        "out": str(out),
        "views": len(plan.cameras),
        "lights": len(plan.lights),
        "size": [layout.grid.cols, layout.grid.rows],
        "invalid_texels": invalid_total,
    }
