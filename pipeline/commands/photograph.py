import json
from pathlib import Path

from acquisition.measurement import Measurement
from btfcore.errors import InputError
from btfcore.storage import atomic_output, check_output_path, write_atomic
from pipeline.commands.common import add_output, positive_int, region_type, seed, size_type
from pipeline.outside_photos import crop_measurement, photograph_sample
from simulators.outside import DISTANCE_FACTOR

#: Constraint kinds that are photographs under one point light (a mean-colour image is not).
PHOTO_KINDS = ("top", "random10")

HELP = "photograph a simulated large sample from outside the dome: constraint photos and board photos (DNG)"
EXAMPLES = """examples:
  btfdome material --family wood --size 128x128 --sampling dome1-13 --out large.zarr
  btfdome photograph large.zarr --kind random10 --board-photos 12 --out outside --sample-truth 32,32,64,64

Writes OUT/photos/photo00.dng ... (with photos.json), OUT/board/board00.dng ..., OUT/outside.json (the
nominal pairs, light positions and the holder board, as [constraints] of a run configuration takes
them) and, with --sample-truth X,Y,W,H, OUT/sample-truth.zarr: that region of the large sample, the
truth of a measured sample placed there (e.g. for 'btfdome simulate --measurement'). The summary
prints the calibrate and rectify commands that take these photos."""


def add_arguments(p):
    p.add_argument("truth", help="measurement of the whole large sample (e.g. from btfdome material)")
    p.add_argument(
        "--kind", default="random10", choices=PHOTO_KINDS, help="which nominal pairs to photograph (random10)"
    )
    p.add_argument(
        "--camera-size", type=size_type, default=(720, 960), metavar="WxH", help="outside camera (default 960x720)"
    )
    p.add_argument("--board-photos", type=positive_int, default=12, help="photos of the board alone (default 12)")
    p.add_argument(
        "--distance",
        type=float,
        default=DISTANCE_FACTOR,
        help=f"camera and light distance in board sides (default {DISTANCE_FACTOR:g})",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the pairs, poses and sensor noise (default 0)")
    p.add_argument("--sample-truth", type=region_type, metavar="X,Y,W,H", help="also write this region's truth")
    add_output(p, "folder to create")


def run(args):
    out = Path(args.out)
    check_output_path(out, args.overwrite)
    if not args.distance > 1:
        raise InputError(f"--distance must be above 1 board side, got {args.distance:g}")
    truth = Measurement(args.truth)
    if args.sample_truth is not None:
        args.sample_truth.check_inside(truth.height, truth.width, f"the large sample {args.truth}")
    h, w = args.camera_size
    with atomic_output(out, overwrite=args.overwrite) as tmp:
        tmp.mkdir()
        photos = photograph_sample(
            args.truth,
            tmp,
            kind=args.kind,
            camera_size=(w, h),
            board_photos=args.board_photos,
            seed=args.seed,
            distance_factor=args.distance,
        )
        if args.sample_truth is not None:
            crop_measurement(args.truth, args.sample_truth, tmp / "sample-truth.zarr")
            photos["sample_truth"] = str(tmp / "sample-truth.zarr")
            photos["sample_at"] = [args.sample_truth.x, args.sample_truth.y]
        photos = json.loads(json.dumps(photos).replace(json.dumps(str(tmp))[1:-1], json.dumps(str(out))[1:-1]))
        write_atomic(tmp / "outside.json", json.dumps(photos, indent=1) + "\n")
    b = photos["holder"]
    board = (
        f"--squares {b['squares'][0]}x{b['squares'][1]} --square-mm {b['square_mm']:g} --marker-mm {b['marker_mm']:g}"
    )
    lights = " ".join(
        "--light-position=flash" if p == "flash" else f"--light-position={','.join(f'{v:.4f}' for v in p)}"
        for p in photos["light_positions"]
    )
    at = photos.get("sample_at", ["X", "Y"])
    summary = "\n".join(
        [
            f"wrote {out}: {len(photos['photos'])} constraint photos, {len(photos['calibration_photos'])} board "
            f"photos{', sample-truth.zarr' if args.sample_truth is not None else ''}; holder board {board}",
            f"  btfdome calibrate camera {out}/board {board} --out photo-cal.json",
            f"  btfdome rectify {out}/photos/*.dng --calibration photo-cal.json --sample SAMPLE.btf "
            f"--nominal {' '.join(photos['nominal'])} {lights} --texels {truth.width}x{truth.height} "
            f"{board} --sample-at {at[0]},{at[1]} --out constraints",
        ]
    )
    return photos, summary
