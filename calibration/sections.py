"""One section of calibration.json from photos: the camera, its poses, or the lights.

Each function checks its output file first (another format, or an unwritable place, is refused before
any work), computes the section, writes it with `update_calibration` (the other sections are kept)
and returns the result dict that `btfdome calibrate ... --json` prints. `btfdome calibrate`, `btfdome
run` and the demo call these same functions.
"""

import logging
from pathlib import Path

import cv2
import numpy as np

from acquisition.image_files import image_files, read_image
from acquisition.session import CaptureSession
from btfcore.errors import DataError, InputError
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path
from calibration import geometric, mirror_sphere
from calibration.calibfile import load_calibration, read_calibration_json, update_calibration
from calibration.matte import light_intensities
from calibration.matte import matte_roughness as fit_matte_roughness
from calibration.photometric_stereo import matte_sphere_check
from calibration.residual_plot import write_residuals_png

__all__ = ["check_calibration_out", "camera_section", "pose_section", "lights_section"]

log = logging.getLogger(__name__)


def check_calibration_out(path):
    """Refuse a bad calibration output before any work: another format, or an unwritable place."""
    path = Path(path)
    if path.exists():
        read_calibration_json(path)
    else:
        check_output_path(path)
    return path


def _bgr(image):
    """The channel order of OpenCV's detectors (`calibration.geometric` takes BGR)."""
    return image[..., ::-1] if image.ndim == 3 else image


def _detect_all(files, spec, labels):
    detections, names, missing = [], [], []
    for f in progress_bar(files, desc="finding the board", unit="image"):
        try:
            detections.append(geometric.detect_board(_bgr(read_image(f)), spec))
            names.append(labels.get(f, f.name))
        except DataError:
            log.info("no %s board in %s", spec.kind, f)
            missing.append(labels.get(f, f.name))
    if not detections:
        raise DataError(
            f"no {spec.kind} board found in any of the {len(files)} images; "
            "check --board, --squares, --square-mm and --dictionary"
        )
    return detections, names, missing


def camera_section(images, spec, out, reject=True, names=None):
    """Intrinsics and distortion from photos (files or folders) of the board `spec`; writes the 'camera'
    section of `out` and the residual picture NAME.residuals.png beside it. `names` label the photos
    (one per file; default the file names). The result's `warnings` say when the calibration is badly
    determined (`calibration.geometric.quality_warnings`)."""
    out = check_calibration_out(out)
    files = image_files(images)
    if names is not None and len(names) != len(files):
        raise InputError(f"{len(names)} names for {len(files)} photos; give one name per photo")
    labels = dict(zip(files, names)) if names is not None else {}
    detections, names, missing = _detect_all(files, spec, labels)
    cal = geometric.calibrate_camera(detections, names, reject=reject)
    warnings = geometric.quality_warnings(cal)
    for warning in warnings:
        log.info("%s: %s", out.name, warning)
    k = cal.intrinsics
    png = out.with_name(out.stem + ".residuals.png")
    per_view = [
        {"file": n, "rms_px": float(r), "used": bool(u), "points": len(d)}
        for n, r, u, d in zip(names, cal.view_rms_px, cal.used, detections)
    ]
    section = {
        "image_size": list(k.image_size),
        "camera_matrix": k.camera_matrix,
        "distortion": k.distortion,
        "distortion_model": "opencv k1 k2 p1 p2 k3",
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "board": spec.as_dict(),
        "residuals": {
            "rms_px": cal.rms_px,
            "per_view": per_view,
            "rejected": cal.rejected,
            "points_rejected": cal.points_rejected,
            "no_board_found": missing,
        },
        "uncertainty": {"std": cal.std, "cross_validation_px": cal.cross_validation_px, "warnings": warnings},
        "view_poses": {n: {"R": cal.rotations[n], "t": cal.translations[n]} for n in cal.rotations},
        "residuals_png": png.name,
    }
    update_calibration(out, "camera", section)
    write_residuals_png(png, cal, warnings)
    return {
        "out": str(out),
        "images": len(files),
        "rms_px": cal.rms_px,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "distortion": k.distortion,
        "views_used": int(cal.used.sum()),
        "view_rms_px_range": [float(cal.view_rms_px.min()), float(cal.view_rms_px.max())],
        "rejected": sorted(cal.rejected),
        "rejected_why": dict(cal.rejected),
        "no_board_found": missing,
        "points_rejected": cal.points_rejected,
        "std": cal.std,
        "cross_validation_px": cal.cross_validation_px,
        "residuals_png": str(png),
        "warnings": warnings,
    }


#: Camera distances whose median is further than this share from the expected one mean a wrong board size.
DISTANCE_TOLERANCE = 0.15


def pose_section(images, spec, out, names=None, expected_distance_mm=None):
    """Extrinsics (board -> camera) of each camera from one photo each of the board `spec`; needs the
    'camera' section of `out`, updates its 'extrinsics' section (other cameras are kept). `names` are
    the cameras' names, one per photo (default: a capture session's camera of each shot, else the file's
    stem). With `expected_distance_mm` (e.g.
    the dome's radius) a median board-to-camera distance off by more than `DISTANCE_TOLERANCE` is
    refused before anything is written: the board's square size is wrong."""
    out = check_calibration_out(out)
    cal = load_calibration(out) if out.exists() else None
    if cal is None or cal.camera_matrix is None or cal.distortion is None:
        raise InputError(
            f"{out} has no camera section (intrinsics and distortion); run 'btfdome calibrate camera' first"
        )
    k = geometric.Intrinsics(cal.camera_matrix, cal.distortion, cal.image_size)
    files = image_files(images)
    names = list(names) if names else _camera_names(files)
    if len(names) != len(files):
        raise InputError(f"{len(names)} --names for {len(files)} photos; give one name per photo")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(
            f"camera name '{repeated[0]}' is given to {names.count(repeated[0])} photos; each camera "
            f"needs its own name (--names, or photos with different file names)"
        )
    extrinsics = dict(cal.document.get("extrinsics") or {})
    poses = {}
    for name, f in zip(names, progress_bar(files, desc="board poses", unit="image")):
        img = read_image(f)
        if (img.shape[1], img.shape[0]) != tuple(cal.image_size):
            raise DataError(
                f"{f.name} is {img.shape[1]}x{img.shape[0]}, the camera was calibrated at "
                f"{cal.image_size[0]}x{cal.image_size[1]}"
            )
        try:
            r, t, res = geometric.board_pose(_bgr(img), spec, k)
        except DataError as e:
            raise DataError(f"{f.name}: {e}") from None
        poses[name] = {"R": r, "t": t, "residual_px": res, "image": f.name, "square_mm": spec.square_mm}
    if expected_distance_mm is not None:
        median = float(np.median([np.linalg.norm(p["t"]) for p in poses.values()]))
        if abs(median / expected_distance_mm - 1) > DISTANCE_TOLERANCE:
            raise DataError(
                f"the board lies {median:.0f} mm from the cameras (median), but they stand "
                f"{expected_distance_mm:.0f} mm from the sample: a board of {spec.square_mm:g} mm squares "
                f"would be {spec.square_mm * expected_distance_mm / median:.3g} mm; check the board's --square-mm"
            )
    extrinsics.update(poses)
    update_calibration(out, "extrinsics", extrinsics)
    return {"out": str(out), "extrinsics": poses}


def _camera_names(files):
    """Each photo's camera name: the journal's camera for a shot of a capture session (SESSION/raw/...),
    else the file's stem."""
    sessions, names = {}, []
    for f in files:
        folder = f.resolve().parent.parent
        if f.resolve().parent.name == "raw" and (folder / "session.json").is_file():
            if folder not in sessions:
                entries = CaptureSession.resume(folder, lock=False).entries.values()
                sessions[folder] = {Path(e["file"]).name: e["camera"] for e in entries}
            names.append(sessions[folder].get(f.name, f.stem))
        else:
            names.append(f.stem)
    return names


def _camera_matrix_for(out, size, orthographic):
    """K and distortion from the json's camera section when it matches the image size, else None."""
    if orthographic or not out.exists():
        return None
    cal = load_calibration(out)
    if cal.camera_matrix is None or tuple(cal.image_size) != tuple(size):
        return None
    return cal.camera_matrix, cal.distortion


def _undistort(points, camera):
    k, dist = camera
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, k, dist, P=k).reshape(-1, 2)


def _matte_check(matte_images, matte_mask, directions, roughness):
    """Roughness (fitted when None), relative intensities and the photometric-stereo check of the matte
    sphere's photos (one per light, in light order)."""
    matte_files = image_files(matte_images)
    if len(matte_files) != len(directions):
        raise InputError(f"{len(matte_files)} matte-sphere photos for {len(directions)} lights; give one per light")
    mask = read_image(matte_mask, gray=True)
    matte = [read_image(f, gray=True) for f in matte_files]
    for f, img in zip(matte_files, matte):
        if img.shape != mask.shape:
            raise InputError(
                f"{f.name}: image size {img.shape[1]}x{img.shape[0]} differs from the matte mask's "
                f"{mask.shape[1]}x{mask.shape[0]}"
            )
    circle = mirror_sphere.fit_sphere_mask(mask)
    inside = mask >= mirror_sphere.MASK_LEVEL * mask.max()
    matte, names = np.stack(matte), [f.name for f in matte_files]
    if roughness is None:
        roughness = fit_matte_roughness(matte, directions, circle, inside, names=names)[0]
    intensities = light_intensities(matte, directions, circle, inside, roughness=roughness, names=names)
    check = matte_sphere_check(matte, directions, circle, inside, intensities, roughness)
    return roughness, intensities, check


def lights_section(images, sphere_mask, out, matte=None, matte_mask=None, matte_roughness=None, orthographic=False):
    """Light directions (camera frame) from mirror-sphere photos, one per light, and `sphere_mask`;
    with `matte` photos and `matte_mask`, relative intensities and a photometric-stereo check under an
    Oren-Nayar model of roughness `matte_roughness` (radians; None: fitted). Writes the 'lights'
    section; perspective when `out`'s camera section has this image size, unless `orthographic`."""
    out = check_calibration_out(out)
    if matte_roughness is not None and not matte:
        raise InputError("--matte-roughness needs --matte, the matte-sphere photos")
    if matte and not matte_mask:
        raise InputError("--matte needs --matte-mask, the mask of the matte sphere")
    if matte_roughness is not None and not 0 <= matte_roughness <= 1:
        raise InputError(f"--matte-roughness must be between 0 (Lambertian) and 1 radian, got {matte_roughness:g}")
    files = image_files(images)
    mask = read_image(sphere_mask, gray=True)
    circle = mirror_sphere.fit_sphere_mask(mask)
    inside = mask >= mirror_sphere.MASK_LEVEL * mask.max()
    highlights = []
    for f in progress_bar(files, desc="finding highlights", unit="image"):
        try:
            highlights.append(mirror_sphere.highlight_position(read_image(f, gray=True), inside))
        except DataError as e:
            raise DataError(f"{f.name}: {e}") from None
    highlights = np.array(highlights)
    camera = _camera_matrix_for(out, mask.shape[::-1], orthographic)
    if camera is None:
        directions = mirror_sphere.mirror_directions(highlights, circle)
    else:
        centre = _undistort([[circle.cx, circle.cy]], camera)[0]
        directions = mirror_sphere.mirror_directions(
            _undistort(highlights, camera), mirror_sphere.Circle(centre[0], centre[1], circle.r), camera[0]
        )
    intensities = check = roughness = None
    if matte:
        roughness, intensities, check = _matte_check(matte, matte_mask, directions, matte_roughness)
    section = {
        "frame": "camera: x right, y up, z towards the camera",
        "projection": "orthographic" if camera is None else "perspective (camera section intrinsics)",
        "directions": directions,
        "intensities": intensities,
        "positions": None,
        "images": [f.name for f in files],
        "highlights_px": highlights,
        "sphere_px": {"cx": circle.cx, "cy": circle.cy, "r": circle.r},
        "matte_check_deg": check,
        "matte_roughness": roughness,
    }
    update_calibration(out, "lights", section)
    return {
        "out": str(out),
        "directions": directions,
        "intensities": intensities,
        "projection": section["projection"],
        "sphere_px": section["sphere_px"],
        "highlights_px": highlights,
        "matte_check_deg": check,
        "matte_roughness": roughness,
        "matte_roughness_fitted": matte_roughness is None,
        "images": section["images"],
    }
