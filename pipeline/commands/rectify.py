import argparse
import json
import sys
from pathlib import Path

from btfcore.errors import FormatError, InputError
from calibration.geometric import board_spec
from pipeline.commands.common import add_output, position_type, size_type, view_light_type
from reprojection.geometry import TexelGrid
from reprojection.photos import CORRECTIONS, FLASH, MAX_DEVIATION_DEG, rectify_photos
from synthesis.btf import CompressedBTF

HELP = "rectify photographs of the whole large sample into a constraint set at nominal directions"
EXAMPLES = """examples:
  btfdome rectify photo00.dng photo01.dng --calibration calibration.json --sample sample.btf \\
      --nominal 0,0/0,0 30,90/30,270 --light-position flash --light-position=-0.1,0.2,0.3 --texels 512x512 \\
      --squares 10x10 --square-mm 15 --sample-at 128,128 --out constraints/
  btfdome rectify --photo-list outside/photos/photos.json --calibration photo-cal.json --sample sample.btf \\
      --texels 64x64 --squares 10x10 --square-mm 3 --sample-at 16,16 --out constraints/
  btfdome rectify photos/*.dng --calibration calibration.json --sample sample.btf --nominal 0,0/0,0 \\
      --flash --texels 256x256 --squares 10x10 --square-mm 8 --sample-at 64,64 --out top/ --json

--nominal VIEW/LIGHT per photo, each THETA,PHI in degrees (sample frame). The light is a point
light at --light-position X,Y,Z metres in the sample frame (origin at the large sample's centre,
z up), or 'flash' (at the camera, whose pose comes from the holder's markers in the photo); give
it once for all photos or once per photo, in the photos' order; --flash is short for every photo.
--sample-at X,Y is where the measured sample's top-left texel lies on the large sample's grid
(as btfdome enlarge takes it). The camera section of --calibration must be of the camera that took the photos
(btfdome calibrate camera with photos of the board)."""


def _light(text):
    if text == FLASH:
        return FLASH
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is neither X,Y,Z in metres nor 'flash'") from None
    return (x, y, z)


def add_arguments(p):
    p.add_argument("photos", nargs="*", help="RAW photos of the large sample on its holder (e.g. .dng)")
    p.add_argument(
        "--photo-list",
        metavar="PHOTOS.json",
        help="instead of PHOTOS, --nominal and --light-position: a list of the photos with each one's nominal "
        "pair and light, as btfdome photograph writes it (photos/photos.json, docs/formats.md)",
    )
    p.add_argument("--calibration", required=True, help="calibration.json with the photos' camera section")
    p.add_argument("--sample", required=True, help="compressed BTF of the measured sample")
    p.add_argument(
        "--nominal",
        nargs="+",
        type=view_light_type,
        metavar="VIEW/LIGHT",
        help="nominal directions, one THETA,PHI/THETA,PHI per photo",
    )
    lights = p.add_mutually_exclusive_group()
    lights.add_argument(
        "--light-position",
        action="append",
        type=_light,
        metavar="X,Y,Z|flash",
        help="point light position (metres, sample frame) or 'flash'; once, or once per photo "
        "(write --light-position=-0.1,0.2,0.3 when X is negative)",
    )
    lights.add_argument("--flash", action="store_true", help="every photo is lit by a flash at the camera")
    p.add_argument("--texels", required=True, type=size_type, metavar="WxH", help="texel grid of the large sample")
    p.add_argument("--pitch-mm", type=float, help="texel size in mm (default: the sample BTF's)")
    p.add_argument("--sample-at", required=True, type=position_type, help="X,Y of the sample on the large grid")
    p.add_argument("--squares", required=True, type=size_type, metavar="CxR", help="holder board squares")
    p.add_argument("--square-mm", required=True, type=float, help="holder board square size in mm")
    p.add_argument("--marker-mm", type=float, help="ArUco marker size in mm (default 0.75 of the square)")
    p.add_argument("--dictionary", default="DICT_4X4_1000", help="ArUco dictionary (default DICT_4X4_1000)")
    p.add_argument(
        "--correction",
        choices=CORRECTIONS,
        default="first-order",
        help="direction correction (default first-order, through the sample's mean ABRDF)",
    )
    p.add_argument(
        "--max-deviation-deg",
        type=float,
        default=MAX_DEVIATION_DEG,
        help=f"texels whose actual view or light is further from the nominal are invalid "
        f"(default {MAX_DEVIATION_DEG:g})",
    )
    add_output(p, "constraint-set folder to write")


def _photo_list(path):
    """(photos, nominals, light positions) of a photo list (photos.json of btfdome photograph)."""
    path = Path(path)
    try:
        entries = json.loads(path.read_text())["photos"]
        photos = [str(path.parent / e["file"]) for e in entries]
        nominals = [view_light_type(e["nominal"]) for e in entries]
        lights = [FLASH if e["flash"] else tuple(float(v) for v in e["light_pos_m"]) for e in entries]
    except FileNotFoundError:
        raise InputError(f"{path}: no such photo list") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError, argparse.ArgumentTypeError):
        raise FormatError(
            f"{path}: not a photo list (JSON with 'photos': [{{file, nominal, flash, light_pos_m}}, ...])"
        ) from None
    if not entries:
        raise FormatError(f"{path}: the photo list is empty")
    return photos, nominals, lights


def run(args):
    if args.photo_list:
        if args.photos or args.nominal or args.light_position or args.flash:
            raise InputError("--photo-list gives the photos, their nominal pairs and lights; give none of them besides")
        args.photos, args.nominal, args.light_position = _photo_list(args.photo_list)
    elif not (args.photos and args.nominal and (args.light_position or args.flash)):
        raise InputError("give the photos with --nominal and --light-position (or --flash), or --photo-list")
    rows, cols = args.texels
    pitch = args.pitch_mm
    if pitch is None:
        pitch = CompressedBTF(args.sample).texel_pitch_mm
        if pitch is None:
            raise InputError(f"{args.sample} records no texel pitch; give --pitch-mm")
    squares_rows, squares_cols = args.squares
    spec = board_spec("charuco", (squares_cols, squares_rows), args.square_mm, args.marker_mm, args.dictionary)
    lights = [FLASH] if args.flash else args.light_position
    result = rectify_photos(
        args.photos,
        args.nominal,
        args.calibration,
        args.sample,
        args.out,
        grid=TexelGrid(rows, cols, pitch),
        board=spec,
        light_positions=lights,
        sample_at=args.sample_at,
        correction=args.correction,
        max_deviation_deg=args.max_deviation_deg,
        overwrite=args.overwrite,
    )
    lines = [
        f"wrote {args.out}: {result['constraints']} constraint(s) on {cols}x{rows} texels "
        f"({args.correction} correction) in {result['seconds']:.1f} s"
    ]
    lines += [
        f"  {f['photo']}: {f['nominal']}, {100 * f['valid_fraction']:.1f}% valid, board residual "
        f"{f['board_residual_px']:.2f} px, view off by {f['view_deviation_deg'][0]:.1f}..."
        f"{f['view_deviation_deg'][1]:.1f} deg, light {f['light_deviation_deg'][0]:.1f}..."
        f"{f['light_deviation_deg'][1]:.1f} deg"
        for f in result["photos"]
    ]
    for warning in result["warnings"]:
        print(f"btfdome rectify: warning: {warning}", file=sys.stderr)
    return result, "\n".join(lines)
