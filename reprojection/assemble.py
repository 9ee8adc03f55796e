"""Assemble a capture session into a measurement: decode, merge brackets, rectify, flat-field.

For each (view, light) of the session's plan: the bracket's RAW files are
decoded linearly (`acquisition.raw`), merged into radiance per second
(`acquisition.hdr`), rectified onto the sample's texel grid with the view's
camera (intrinsics and board pose from `calibration.json`), and divided by the
camera's flat-field gain: the rectified image, per second, of a uniform
reference of known radiance (a light panel or integrating sphere in place of
the sample) captured by the same camera; then the colour matrix of the
calibration, if it has one (else the measurement stays in camera RGB). One
view at a time is held in memory.
"""

from dataclasses import dataclass

import numpy as np

from acquisition.errors import DataError, InputError
from acquisition.hdr import merge_brackets
from acquisition.measurement import MeasurementWriter
from acquisition.progress import progress_bar
from acquisition.raw import decode_linear
from acquisition.session import CaptureSession
from acquisition.storage import check_output_path
from calibration.color import apply_color_matrix
from reprojection.geometry import PinholeCamera, TexelGrid, camera_from_board_pose
from reprojection.rectify import rectify

__all__ = ["SampleLayout", "dome_cameras_from_calibration", "flat_field_gains", "assemble_session",
           "MAX_INVALID_FRACTION"]

#: Texels saturated in every exposure (or outside a photo) beyond this fraction of an image are an error.
MAX_INVALID_FRACTION = 0.01
#: Gains below this fraction of a camera's median gain mark texels the flat field did not light.
_MIN_RELATIVE_GAIN = 0.05


@dataclass(frozen=True)
class SampleLayout:
    """Where the sample lies: its texel grid and the board of the holder around it (mm)."""

    grid: TexelGrid
    board_size_mm: tuple


def dome_cameras_from_calibration(calibration, camera_indices):
    """{dome camera index: PinholeCamera in board coordinates (metres)} from a loaded calibration."""
    if calibration.camera_matrix is None:
        raise InputError(f"{calibration.path} has no camera section; run 'btfdome calibrate camera' first")
    cameras = {}
    for index in camera_indices:
        name = f"cam{index:03d}"
        if name not in calibration.extrinsics:
            raise InputError(f"{calibration.path} has no pose for camera {name}; run 'btfdome calibrate pose' "
                             f"with a photo of every dome camera (--names {name} ...)")
        cameras[index] = calibration.extrinsics[name]
    return cameras


def _camera(calibration, pose, layout):
    R_board, t_board_mm = pose
    return camera_from_board_pose(calibration.image_size, calibration.camera_matrix, calibration.distortion,
                                  R_board, np.asarray(t_board_mm) / 1000.0, layout.board_size_mm)


def _merged(session, view, light, brackets):
    raws = []
    for b in range(brackets):
        entry = session.entries[(view, light, b)]
        raw = decode_linear(session.folder / entry["file"])
        raws.append((raw.rgb, entry["exposure_us"] / 1e6, raw.saturated))
    return merge_brackets(raws)


def _rectified(session, calibration, poses, layout, view, light):
    radiance, valid = _merged(session, view, light, len(session.plan.exposures_us))
    camera = _camera(calibration, poses[session.plan.cameras[view]], layout)
    if (radiance.shape[1], radiance.shape[0]) != camera.size:
        raise DataError(f"photos of {radiance.shape[1]}x{radiance.shape[0]} pixels, but the camera was calibrated "
                        f"at {camera.size[0]}x{camera.size[1]}")
    return rectify(radiance, camera, layout.grid, invalid=~valid)


def _open_complete(folder, kind):
    session = CaptureSession.resume(folder, lock=False)
    if session.plan.kind != kind:
        raise InputError(f"{session.folder} holds a {session.plan.kind} plan where a {kind} session is needed "
                         "(the sample's session first, the flat field's with --flat-session)")
    missing = session.remaining()
    if missing:
        raise InputError(f"{session.folder} is missing {len(missing)} of {len(session.plan.shots())} shots; "
                         "finish it with btfdome capture --resume")
    return session


def flat_field_gains(session, calibration, layout, reference_radiance, *, progress=True):
    """{dome camera index: gain (rows, cols, 3)}: rectified value per second per unit radiance, averaged
    over the lights of the (complete, flatfield) `session`."""
    if not reference_radiance > 0:
        raise InputError(f"flat-field reference radiance must be positive, got {reference_radiance}")
    plan = session.plan
    poses = dome_cameras_from_calibration(calibration, set(plan.cameras))
    gains = {}
    for v in progress_bar(range(len(plan.cameras)), desc="flat field", unit="view", enabled=progress):
        images = [_rectified(session, calibration, poses, layout, v, li) for li in range(len(plan.lights))
                  if plan.wanted(v, li)]
        if not all(r.valid.all() for r in images):
            raise DataError(f"the flat field of camera cam{plan.cameras[v]:03d} does not cover the whole sample "
                            "(saturated or outside the photo); shoot it with a shorter exposure")
        gain = np.mean([r.values for r in images], axis=0) / reference_radiance
        if np.any(gain <= _MIN_RELATIVE_GAIN * np.median(gain)):
            raise DataError(f"the flat field of camera cam{plan.cameras[v]:03d} is dark in places; is the "
                            "reference in place and lit?")
        gains[plan.cameras[v]] = gain.astype(np.float32)
    return gains


def assemble_session(session_dir, calibration, layout, out, *, flat_session_dir, flat_radiance, overwrite=False,
                     progress=True):
    """Write the measurement of a complete measurement session to `out`, flat-fielded with a complete
    flatfield session of a reference of `flat_radiance`; returns a summary dict."""
    check_output_path(out, overwrite)
    session = _open_complete(session_dir, "measurement")
    flat = _open_complete(flat_session_dir, "flatfield")
    plan = session.plan
    poses = dome_cameras_from_calibration(calibration, set(plan.cameras))
    missing = sorted(set(plan.cameras) - set(flat.plan.cameras))
    if missing:
        raise InputError(f"the flat session has no shot of camera(s) {', '.join(f'cam{i:03d}' for i in missing)}")
    gains = flat_field_gains(flat, calibration, layout, flat_radiance, progress=progress)
    invalid_counts = []
    matrix = calibration.color_matrix
    writer = MeasurementWriter(out, np.array(plan.view_dirs), np.array(plan.light_dirs), layout.grid.shape,
                               texel_pitch_mm=layout.grid.pitch_mm, overwrite=overwrite,
                               color_space="camera-rgb" if matrix is None else "linear-rec709",
                               provenance={"source": "btfdome assemble", "session": str(session.folder),
                                           "plan_id": plan.plan_id, "calibration": str(calibration.path)})
    with writer:
        for v in progress_bar(range(len(plan.cameras)), desc="assemble", unit="view", enabled=progress):
            gain = gains[plan.cameras[v]]
            images = []
            for li in range(len(plan.lights)):
                r = _rectified(session, calibration, poses, layout, v, li)
                invalid = int((~r.valid).sum())
                if invalid > MAX_INVALID_FRACTION * r.valid.size:
                    raise DataError(f"view {v} light {li}: {invalid} texels saturated in every exposure or outside "
                                    "the photo; capture with more --brackets or check the calibration")
                invalid_counts.append(invalid)
                values = r.values / gain
                if matrix is not None:
                    values = apply_color_matrix(matrix, values)
                images.append(np.maximum(values, 0.0))
            writer.write_view(v, np.stack(images))
    return {"out": str(out), "views": len(plan.cameras), "lights": len(plan.lights),
            "size": [layout.grid.cols, layout.grid.rows], "invalid_texels": int(sum(invalid_counts))}
