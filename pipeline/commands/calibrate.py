"""`btfdome calibrate camera|color|lights|pose`: write or update one section of calibration.json."""

import argparse
from pathlib import Path

import cv2
import numpy as np

from acquisition.raw import decode_linear
from btfcore.errors import DataError, FormatError, InputError
from btfcore.images import read_exr
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path
from calibration import color as color_cal
from calibration import geometric, lights
from calibration.calibfile import load_calibration, read_calibration_json, update_calibration
from calibration.light_files import read_light_file, write_lp
from calibration.residual_plot import write_residuals_png

HELP = "calibrate the camera, colour or lights (writes or updates calibration.json)"
EXAMPLES = """examples:
  btfdome calibrate camera photos/ --board charuco --squares 8x8 --square-mm 25.4 --marker-mm 19.05 \\
      --dictionary DICT_4X4_1000 --out calibration.json
  btfdome calibrate camera chess/*.png --board chessboard --squares 11x11 --square-mm 25.4 --out calibration.json
  btfdome calibrate color chart.dng --out calibration.json --json
  btfdome calibrate lights chrome.*.png --sphere-mask chrome.mask.png --out calibration.json --lp-out dome.lp
  btfdome calibrate lights-file dome.lp --out calibration.json
  btfdome calibrate pose cam00.jpg cam01.jpg --board charuco --squares 8x8 --square-mm 25.4 --out calibration.json

An existing calibration.json is updated: only the section being calibrated is
replaced (no --overwrite needed); a file of any other format is refused."""

#: Camera RAW files (decoded linearly, e.g. the dome's own shots from a capture session).
_RAW_SUFFIXES = (".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".pef")
_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".exr") + _RAW_SUFFIXES


def _squares(text):
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not COLUMNSxROWS of squares (e.g. 8x8)") from None
    return cols, rows


def _add_board(p):
    p.add_argument("--board", choices=("charuco", "chessboard"), default="charuco", help="board type (charuco)")
    p.add_argument(
        "--squares",
        type=_squares,
        required=True,
        help="COLUMNSxROWS of squares (not inner corners): 8x8, or 11x11 for a 10x10-corner chessboard",
    )
    p.add_argument("--square-mm", type=float, required=True, help="side of one square in mm")
    p.add_argument("--marker-mm", type=float, help="ChArUco marker side in mm (default 0.75 of the square)")
    p.add_argument("--dictionary", default="DICT_4X4_1000", help="ChArUco ArUco dictionary (DICT_4X4_1000)")


def _add_common(p):
    p.add_argument("--out", required=True, help="calibration.json to write, or to update if it exists")
    # the calibrate parser's own --json sits before KIND; this one is accepted after it too
    p.add_argument(
        "--json",
        action="store_true",
        default=argparse.SUPPRESS,
        help="print one JSON object with the results on stdout",
    )


def add_arguments(p):
    sub = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    cam = sub.add_parser(
        "camera",
        help="intrinsics and distortion from photos of a board",
        description="Intrinsics and distortion from photos of a ChArUco board or chessboard, "
        "with outlier rejection; writes the 'camera' section and a residual picture "
        "NAME.residuals.png next to the json.",
    )
    cam.add_argument("images", nargs="+", metavar="IMAGES_OR_FOLDER", help="photos, or folders of photos")
    _add_board(cam)
    cam.add_argument("--no-reject", action="store_true", help="keep every view and point (plain OpenCV)")
    _add_common(cam)
    col = sub.add_parser(
        "color",
        help="colour-correction matrix from a RAW photo of a ColorChecker Classic 24",
        description="Colour-correction matrix (camera linear RGB -> linear Rec.709) from a RAW "
        "photo of a ColorChecker Classic 24; writes the 'color' section.",
    )
    col.add_argument("raw", metavar="RAW_FILE", help="camera RAW file (e.g. .dng, .cr2)")
    col.add_argument(
        "--model",
        choices=color_cal.COLOR_MODELS,
        default="linear",
        help="linear: 3x3 (default, keeps black black); affine: 3x4",
    )
    _add_common(col)
    lig = sub.add_parser(
        "lights",
        help="light directions from photos of a mirror sphere",
        description="Light directions (camera frame: x right, y up, z towards the camera) from "
        "photos of a mirror sphere, one photo per light; optional relative "
        "intensities from a matte sphere; writes the 'lights' section.",
    )
    lig.add_argument("images", nargs="+", metavar="IMAGES", help="mirror-sphere photos, one per light, in light order")
    lig.add_argument("--sphere-mask", required=True, help="image, white where the mirror sphere is")
    lig.add_argument("--matte", nargs="+", metavar="IMAGE", help="matte-sphere photos, same lights, same order")
    lig.add_argument("--matte-mask", help="mask of the matte sphere (required with --matte)")
    lig.add_argument(
        "--matte-roughness",
        type=float,
        metavar="SIGMA",
        help="Oren-Nayar roughness of the matte sphere in radians, 0 = Lambertian "
        "(default: fitted to the sphere's own shape)",
    )
    lig.add_argument(
        "--orthographic",
        action="store_true",
        help="assume an orthographic view even when the json holds intrinsics of this image size",
    )
    lig.add_argument("--lp-out", metavar="FILE.lp", help="also write the directions as a Relight .lp file")
    _add_common(lig)
    lfile = sub.add_parser(
        "lights-file",
        help="light directions from a Relight .lp or .dome file",
        description="Light directions (and a .dome's positions in mm) from the files labs already have: "
        "Relight's .lp ([count line,] [FILE] x y z per light, spaces or tabs) or .dome JSON; "
        "writes the 'lights' section.",
    )
    lfile.add_argument("file", metavar="FILE", help="Relight .lp or .dome file")
    lfile.add_argument("--lp-out", metavar="FILE.lp", help="also write the directions as a Relight .lp file")
    _add_common(lfile)
    pose = sub.add_parser(
        "pose",
        help="camera extrinsics from photos of the board under the sample",
        description="Extrinsics (board -> camera) of each camera from one photo of the "
        "ChArUco board around the sample; needs the 'camera' section; "
        "updates the 'extrinsics' section (other cameras are kept).",
    )
    pose.add_argument("images", nargs="+", metavar="IMAGES", help="one photo per camera")
    pose.add_argument("--names", nargs="+", help="camera names, one per photo (default: file stems)")
    _add_board(pose)
    _add_common(pose)


def _check_out(path):
    """Refuse a bad --out before any work: another format, or an unwritable place."""
    path = Path(path)
    if path.exists():
        read_calibration_json(path)
    else:
        check_output_path(path)
    return path


def _image_files(items):
    files = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES and not f.name.startswith("."))
            if not found:
                raise InputError(f"{p}: folder holds no images ({', '.join(_IMAGE_SUFFIXES)})")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not files:
        raise InputError("no images given")
    return files


def _read(path, gray=False):
    """An image as stored (BGR, any depth), or as linear float grey (H, W) in [0, 1] with `gray`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.suffix.lower() == ".exr":
        img = read_exr(path)[..., ::-1]
    elif path.suffix.lower() in _RAW_SUFFIXES:
        img = decode_linear(path).rgb[..., ::-1]
    else:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FormatError(f"{path}: not a readable image")
    if not gray:
        return img
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(img.dtype, 1.0)
    img = img.astype(np.float64) / scale
    return img[..., :3].mean(axis=2) if img.ndim == 3 else img


def _spec(args):
    return geometric.board_spec(args.board, args.squares, args.square_mm, args.marker_mm, args.dictionary)


def _detect_all(files, spec):
    detections, names, missing = [], [], []
    for f in progress_bar(files, desc="finding the board", unit="image"):
        try:
            detections.append(geometric.detect_board(_read(f), spec))
            names.append(f.name)
        except DataError:
            missing.append(f.name)
    if not detections:
        raise DataError(
            f"no {spec.kind} board found in any of the {len(files)} images; "
            "check --board, --squares, --square-mm and --dictionary"
        )
    return detections, names, missing


def _camera(args):
    out = _check_out(args.out)
    spec = _spec(args)
    files = _image_files(args.images)
    detections, names, missing = _detect_all(files, spec)
    cal = geometric.calibrate_camera(detections, names, reject=not args.no_reject)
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
        "uncertainty": {"std": cal.std, "cross_validation_px": cal.cross_validation_px},
        "view_poses": {n: {"R": cal.rotations[n], "t": cal.translations[n]} for n in cal.rotations},
        "residuals_png": png.name,
    }
    update_calibration(out, "camera", section)
    write_residuals_png(png, cal)
    result = {
        "out": str(out),
        "rms_px": cal.rms_px,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "distortion": k.distortion,
        "views_used": int(cal.used.sum()),
        "rejected": sorted(cal.rejected),
        "no_board_found": missing,
        "points_rejected": cal.points_rejected,
        "std": cal.std,
        "cross_validation_px": cal.cross_validation_px,
        "residuals_png": str(png),
    }
    lines = [
        f"{out}: camera from {int(cal.used.sum())} of {len(files)} images, RMS {cal.rms_px:.3f} px",
        f"  fx {k.fx:.1f} +- {cal.std['fx']:.1f}, fy {k.fy:.1f} +- {cal.std['fy']:.1f}, "
        f"cx {k.cx:.1f} +- {cal.std['cx']:.1f}, cy {k.cy:.1f} +- {cal.std['cy']:.1f} px",
        f"  per view RMS {cal.view_rms_px.min():.3f} .. {cal.view_rms_px.max():.3f} px; "
        f"{cal.points_rejected} outlier points dropped",
    ]
    if cal.cross_validation_px:
        cv = cal.cross_validation_px
        lines.append(
            f"  half-set cross-check: projections differ by {cv['mean']:.2f} px on average "
            f"(max {cv['max']:.2f}) inside the corners' hull"
        )
    lines += [f"  rejected {n}: {why}" for n, why in cal.rejected.items()]
    lines += [f"  no board found in {n}" for n in missing]
    lines.append(f"  residual picture: {png}")
    return result, "\n".join(lines)


def _color(args):
    out = _check_out(args.out)
    raw = decode_linear(args.raw)
    cal = color_cal.calibrate_color(raw.rgb, args.model, raw.saturated)
    fit = cal.fit
    section = {
        "model": fit.model,
        "matrix": fit.matrix,
        "delta_e": fit.delta_e,
        "delta_e_mean": fit.delta_e_mean,
        "input": "linear camera RGB from acquisition.raw.decode_linear (no white balance, no colour "
        "conversion), 0 = black level, 1 = white level",
        "output": "linear-rec709",
        "reference": "ColorChecker Classic 24, X-Rite 2005 CIELAB D50; Delta E 2000 in CIELAB D50 (Bradford)",
        "by_model": {m: {"matrix": f.matrix, "delta_e_mean": f.delta_e_mean} for m, f in cal.fits.items()},
        "patch_rgb": cal.camera_rgb,
        "clipped": cal.clipped,
        "patch_outlines_px": cal.outlines,
        "source": Path(args.raw).name,
    }
    update_calibration(out, "color", section)
    result = {
        "out": str(out),
        "model": fit.model,
        "matrix": fit.matrix,
        "delta_e_mean": fit.delta_e_mean,
        "delta_e": fit.delta_e,
        "delta_e_max": float(fit.delta_e.max()),
        "delta_e_mean_by_model": {m: f.delta_e_mean for m, f in cal.fits.items()},
        "clipped_patches": [int(i) + 1 for i in np.flatnonzero(cal.clipped)],
    }
    worst = np.argsort(-fit.delta_e)[:3]
    others = ", ".join(f"{m} {f.delta_e_mean:.2f}" for m, f in cal.fits.items() if m != fit.model)
    summary = (
        f"{out}: colour matrix ({fit.model}) from {Path(args.raw).name}: mean Delta E 2000 "
        f"{fit.delta_e_mean:.2f}, max {fit.delta_e.max():.2f} (patches "
        f"{', '.join(f'{i + 1}: {fit.delta_e[i]:.2f}' for i in worst)}); {others}"
    )
    if cal.clipped.any():
        summary += f"\n  clipped patches left out of the fit: {result['clipped_patches']}"
    return result, summary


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


def _lights(args):
    out = _check_out(args.out)
    files = _image_files(args.images)
    mask = _read(args.sphere_mask, gray=True)
    circle = lights.fit_sphere_mask(mask)
    inside = mask >= lights.MASK_LEVEL * mask.max()
    highlights = []
    for f in progress_bar(files, desc="finding highlights", unit="image"):
        img = _read(f, gray=True)
        try:
            highlights.append(lights.highlight_position(img, inside))
        except DataError as e:
            raise DataError(f"{f.name}: {e}") from None
    highlights = np.array(highlights)
    camera = _camera_matrix_for(out, mask.shape[::-1], args.orthographic)
    if camera is None:
        directions = lights.mirror_directions(highlights, circle)
    else:
        centre = _undistort([[circle.cx, circle.cy]], camera)[0]
        directions = lights.mirror_directions(
            _undistort(highlights, camera), lights.Circle(centre[0], centre[1], circle.r), camera[0]
        )
    intensities = check = roughness = None
    if args.matte_roughness is not None and not args.matte:
        raise InputError("--matte-roughness needs --matte, the matte-sphere photos")
    if args.matte:
        if not args.matte_mask:
            raise InputError("--matte needs --matte-mask, the mask of the matte sphere")
        if args.matte_roughness is not None and not 0 <= args.matte_roughness <= 1:
            raise InputError(
                f"--matte-roughness must be between 0 (Lambertian) and 1 radian, got {args.matte_roughness:g}"
            )
        matte_files = _image_files(args.matte)
        if len(matte_files) != len(files):
            raise InputError(f"{len(matte_files)} matte-sphere photos for {len(files)} lights; give one per light")
        matte_mask = _read(args.matte_mask, gray=True)
        matte = [_read(f, gray=True) for f in matte_files]
        for f, img in zip(matte_files, matte):
            if img.shape != matte_mask.shape:
                raise InputError(
                    f"{f.name}: image size {img.shape[1]}x{img.shape[0]} differs from the matte mask's "
                    f"{matte_mask.shape[1]}x{matte_mask.shape[0]}"
                )
        matte_circle = lights.fit_sphere_mask(matte_mask)
        matte_inside = matte_mask >= lights.MASK_LEVEL * matte_mask.max()
        matte, names = np.stack(matte), [f.name for f in matte_files]
        roughness = args.matte_roughness
        if roughness is None:
            roughness = lights.matte_roughness(matte, directions, matte_circle, matte_inside, names=names)[0]
        intensities = lights.light_intensities(
            matte, directions, matte_circle, matte_inside, roughness=roughness, names=names
        )
        check = lights.matte_sphere_check(matte, directions, matte_circle, matte_inside, intensities, roughness)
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
    if args.lp_out:
        check_output_path(args.lp_out)
    update_calibration(out, "lights", section)
    if args.lp_out:
        write_lp(args.lp_out, directions, [f.name for f in files])
    theta = np.degrees(np.arccos(np.clip(directions[:, 2], -1, 1)))
    result = {
        "out": str(out),
        "directions": directions,
        "intensities": intensities,
        "projection": section["projection"],
        "sphere_px": section["sphere_px"],
        "highlights_px": highlights,
        "matte_check_deg": check,
        "matte_roughness": roughness,
    }
    summary = (
        f"{out}: {len(files)} light directions ({section['projection']}), sphere at "
        f"({circle.cx:.2f}, {circle.cy:.2f}) px, radius {circle.r:.2f} px; angle from the view axis "
        f"{theta.min():.1f} .. {theta.max():.1f} deg"
    )
    if intensities is not None:
        model = (
            "Lambertian"
            if roughness == 0
            else f"Oren-Nayar roughness {roughness:g} rad{'' if args.matte_roughness is not None else ', fitted'}"
        )
        summary += (
            f"; relative intensities {intensities.min():.3f} .. {intensities.max():.3f} "
            f"(matte sphere: {model})\n"
            f"  check: photometric stereo on the matte sphere gives normals {check['mean']:.2f} deg "
            f"(median {check['median']:.2f}) from the sphere's own; with equal intensities "
            f"{check['equal_intensities_mean']:.2f} (median {check['equal_intensities_median']:.2f})"
        )
    return result, summary


def _pose(args):
    out = _check_out(args.out)
    cal = load_calibration(out) if out.exists() else None
    if cal is None or cal.camera_matrix is None or cal.distortion is None:
        raise InputError(
            f"{out} has no camera section (intrinsics and distortion); run 'btfdome calibrate camera' first"
        )
    k = geometric.Intrinsics(cal.camera_matrix, cal.distortion, cal.image_size)
    spec = _spec(args)
    files = _image_files(args.images)
    names = args.names or [f.stem for f in files]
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
        img = _read(f)
        if (img.shape[1], img.shape[0]) != tuple(cal.image_size):
            raise DataError(
                f"{f.name} is {img.shape[1]}x{img.shape[0]}, the camera was calibrated at "
                f"{cal.image_size[0]}x{cal.image_size[1]}"
            )
        try:
            r, t, res = geometric.board_pose(img, spec, k)
        except DataError as e:
            raise DataError(f"{f.name}: {e}") from None
        poses[name] = {"R": r, "t": t, "residual_px": res, "image": f.name}
    extrinsics.update(poses)
    update_calibration(out, "extrinsics", extrinsics)
    result = {"out": str(out), "extrinsics": poses}
    lines = [f"{out}: extrinsics of {len(poses)} camera(s)"]
    lines += [
        f"  {n}: distance {np.linalg.norm(p['t']):.1f} mm, residual {p['residual_px']:.3f} px" for n, p in poses.items()
    ]
    return result, "\n".join(lines)


def _lights_file(args):
    out = _check_out(args.out)
    if args.lp_out:
        check_output_path(args.lp_out)
    f = read_light_file(args.file)
    directions = f.unit_directions()
    section = {
        "frame": "camera: x right, y up, z towards the camera",
        "projection": f"from {Path(args.file).name}",
        "directions": directions,
        "intensities": None,
        "positions": f.positions,
        "images": list(f.names) if f.names else None,
        "source_file": str(args.file),
    }
    update_calibration(out, "lights", section)
    if args.lp_out:
        write_lp(args.lp_out, f.directions, f.names)
    result = {"out": str(out), "directions": directions, "positions": f.positions, "names": f.names}
    theta = np.degrees(np.arccos(np.clip(directions[:, 2], -1, 1)))
    summary = (
        f"{out}: {len(directions)} light directions from {args.file}"
        + (", with positions (mm)" if f.positions is not None else "")
        + f"; angle from the view axis {theta.min():.1f} .. {theta.max():.1f} deg"
    )
    return result, summary


def run(args):
    kinds = {"camera": _camera, "color": _color, "lights": _lights, "lights-file": _lights_file, "pose": _pose}
    return kinds[args.kind](args)
