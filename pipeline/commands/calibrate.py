"""`btfdome calibrate camera|color|lights|pose`: write or update one section of calibration.json."""

import argparse
from pathlib import Path

import numpy as np

from acquisition.raw import decode_linear
from btfcore.errors import InputError
from btfcore.storage import check_output_path
from calibration import color as color_cal
from calibration import geometric
from calibration.calibfile import update_calibration
from calibration.light_files import read_light_file, write_lp
from calibration.sections import camera_section, check_calibration_out, lights_section, pose_section
from pipeline.commands.common import add_verbose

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
    add_verbose(p)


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
        choices=list(color_cal.COLOR_MODELS),
        default=color_cal.DEFAULT_COLOR_MODEL,
        help="linear: 3x3; affine: 3x4; root-polynomial: 3x6 (Finlayson 2015); "
        f"default {color_cal.DEFAULT_COLOR_MODEL}",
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
    pose.add_argument(
        "--names",
        nargs="+",
        help="camera names, one per photo (default: for shots of a capture session, their camera "
        "from its journal, e.g. cam007; else the file stems)",
    )
    pose.add_argument(
        "--distance-mm",
        type=float,
        help="the cameras' distance from the sample (e.g. the dome's radius, 650 for Dome I): a median "
        "board distance 15%% off it is refused (a wrong --square-mm)",
    )
    _add_board(pose)
    _add_common(pose)


def _spec(args):
    return geometric.board_spec(args.board, args.squares, args.square_mm, args.marker_mm, args.dictionary)


def _camera(args):
    r = camera_section(args.images, _spec(args), args.out, reject=not args.no_reject)
    std = r["std"]
    lines = [
        f"{r['out']}: camera from {r['views_used']} of {r['images']} images, RMS {r['rms_px']:.3f} px",
        f"  fx {r['fx']:.1f} +- {std['fx']:.1f}, fy {r['fy']:.1f} +- {std['fy']:.1f}, "
        f"cx {r['cx']:.1f} +- {std['cx']:.1f}, cy {r['cy']:.1f} +- {std['cy']:.1f} px",
        f"  per view RMS {r['view_rms_px_range'][0]:.3f} .. {r['view_rms_px_range'][1]:.3f} px over every "
        f"detected point (the fit's RMS above leaves out the {r['points_rejected']} outlier points dropped"
        " and the rejected views)",
    ]
    if r["cross_validation_px"]:
        cv = r["cross_validation_px"]
        lines.append(
            f"  half-set cross-check: projections differ by {cv['mean']:.2f} px on average "
            f"(max {cv['max']:.2f}) inside the corners' hull"
        )
    lines += [f"  rejected {n}: {why}" for n, why in r["rejected_why"].items()]
    lines += [f"  no board found in {n}" for n in r["no_board_found"]]
    lines.append(f"  residual picture: {r['residuals_png']}")
    lines += [f"  warning: {w}" for w in r["warnings"]]
    return r, "\n".join(lines)


def _color(args):
    out = check_calibration_out(args.out)
    raw = decode_linear(args.raw)
    cal = color_cal.calibrate_color(raw.rgb, args.model, raw.saturated)
    fit = cal.fit
    section = {
        "model": fit.model,
        "matrix": fit.matrix,
        "delta_e": fit.delta_e,
        "delta_e_mean": fit.delta_e_mean,
        "delta_e_leave_one_out": cal.delta_e_loo[fit.model],
        "delta_e_mean_leave_one_out": cal.delta_e_mean_leave_one_out,
        "input": "linear camera RGB from acquisition.raw.decode_linear (no white balance, no colour "
        "conversion), 0 = black level, 1 = white level",
        "output": "linear-rec709",
        "reference": "ColorChecker Classic 24, X-Rite 2005 CIELAB D50; Delta E 2000 in CIELAB D50 (Bradford)",
        "by_model": {
            m: {
                "matrix": f.matrix,
                "delta_e_mean": f.delta_e_mean,
                "delta_e_mean_leave_one_out": cal.delta_e_mean_leave_one_out_by_model[m],
            }
            for m, f in cal.fits.items()
        },
        "patch_rgb": cal.camera_rgb,
        "grey_offset": cal.grey.offset,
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
        "delta_e_mean_leave_one_out": cal.delta_e_mean_leave_one_out,
        "delta_e": fit.delta_e,
        "delta_e_leave_one_out": cal.delta_e_loo[fit.model],
        "delta_e_max": float(fit.delta_e.max()),
        "delta_e_mean_by_model": {m: f.delta_e_mean for m, f in cal.fits.items()},
        "delta_e_mean_leave_one_out_by_model": cal.delta_e_mean_leave_one_out_by_model,
        "clipped_patches": [int(i) + 1 for i in np.flatnonzero(cal.clipped)],
        "grey_offset": cal.grey.offset,
        "grey_residual": cal.grey.residual,
        "warnings": cal.warnings,
    }
    worst = np.argsort(-fit.delta_e)[:3]
    loo = cal.delta_e_mean_leave_one_out_by_model
    others = ", ".join(f"{m} {f.delta_e_mean:.2f} / {loo[m]:.2f}" for m, f in cal.fits.items() if m != fit.model)
    summary = (
        f"{out}: colour matrix ({fit.model}) from {Path(args.raw).name}: mean Delta E 2000 "
        f"{fit.delta_e_mean:.2f}, leave-one-patch-out {cal.delta_e_mean_leave_one_out:.2f}, max "
        f"{fit.delta_e.max():.2f} (patches {', '.join(f'{i + 1}: {fit.delta_e[i]:.2f}' for i in worst)}); "
        f"others (in-sample / leave-one-out): {others}"
    )
    if cal.clipped.any():
        summary += f"\n  clipped patches left out of the fit: {result['clipped_patches']}"
    summary += "".join(f"\n  warning: {w}" for w in cal.warnings)
    return result, summary


def _lights(args):
    if args.lp_out:
        check_output_path(args.lp_out)
    r = lights_section(
        args.images,
        args.sphere_mask,
        args.out,
        matte=args.matte,
        matte_mask=args.matte_mask,
        matte_roughness=args.matte_roughness,
        orthographic=args.orthographic,
    )
    directions, circle, intensities = r["directions"], r["sphere_px"], r["intensities"]
    if args.lp_out:
        write_lp(args.lp_out, directions, r["images"])
    theta = np.degrees(np.arccos(np.clip(directions[:, 2], -1, 1)))
    summary = (
        f"{r['out']}: {len(directions)} light directions ({r['projection']}), sphere at "
        f"({circle['cx']:.2f}, {circle['cy']:.2f}) px, radius {circle['r']:.2f} px; angle from the view axis "
        f"{theta.min():.1f} .. {theta.max():.1f} deg"
    )
    if intensities is not None:
        roughness, check = r["matte_roughness"], r["matte_check_deg"]
        model = (
            "Lambertian"
            if roughness == 0
            else f"Oren-Nayar roughness {roughness:g} rad{', fitted' if r['matte_roughness_fitted'] else ''}"
        )
        summary += (
            f"; relative intensities {intensities.min():.3f} .. {intensities.max():.3f} "
            f"(matte sphere: {model})\n"
            f"  check: photometric stereo on the matte sphere gives normals {check['mean']:.2f} deg "
            f"(median {check['median']:.2f}) from the sphere's own; with equal intensities "
            f"{check['equal_intensities_mean']:.2f} (median {check['equal_intensities_median']:.2f})"
        )
    return r, summary


def _pose(args):
    if args.distance_mm is not None and not args.distance_mm > 0:
        raise InputError(f"--distance-mm must be positive, got {args.distance_mm:g}")
    r = pose_section(args.images, _spec(args), args.out, names=args.names, expected_distance_mm=args.distance_mm)
    lines = [f"{r['out']}: extrinsics of {len(r['extrinsics'])} camera(s)"]
    lines += [
        f"  {n}: distance {np.linalg.norm(p['t']):.1f} mm, residual {p['residual_px']:.3f} px"
        for n, p in r["extrinsics"].items()
    ]
    return r, "\n".join(lines)


def _lights_file(args):
    out = check_calibration_out(args.out)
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
