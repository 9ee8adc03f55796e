from calibration.calibfile import load_calibration
from pipeline.commands.common import add_output, size_type
from reprojection.assemble import SampleLayout, assemble_session
from synthesis.distributed import connect

HELP = "assemble a capture session into a measurement (decode, merge brackets, rectify, flat-field)"
EXAMPLES = """examples:
  btfdome assemble sessions/wood-s1 --calibration calibration.json --flat-session sessions/flat1 \\
      --flat-radiance 0.5 --texels 512x512 --pitch-mm 0.2 --squares 8x8 --square-mm 25.4 --out wood.zarr

The sample lies centred on the holder's ChArUco board of --squares x --square-mm (the board the
camera poses were calibrated with, 'btfdome calibrate pose'); --texels and --pitch-mm give the texel
grid of the sample region. The flat session is a 'btfdome capture --plan flatfield' of a uniform
reference of --flat-radiance (e.g. a light panel) in place of the sample, with the same cameras.
With --scheduler tcp://HOST:8786 the RAW decoding and rectification of every image runs on a dask
cluster (the workers need the same paths); the measurement is written here."""


def add_arguments(p):
    p.add_argument("session", help="complete capture session of a measurement plan")
    p.add_argument("--calibration", required=True, help="calibration.json with camera and extrinsics sections")
    p.add_argument("--flat-session", required=True, help="complete flatfield session of the same cameras")
    p.add_argument("--flat-radiance", type=float, required=True, help="radiance of the flat-field reference")
    p.add_argument("--texels", type=size_type, required=True, metavar="WxH", help="texel grid of the sample")
    p.add_argument("--pitch-mm", type=float, required=True, help="texel size in mm")
    p.add_argument("--squares", type=size_type, required=True, metavar="CxR", help="board squares (columns x rows)")
    p.add_argument("--square-mm", type=float, required=True, help="board square size in mm")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="dask.distributed scheduler: decode and rectify one image per task on its workers, which "
        "must see the session folders at the same paths (default: local threads)",
    )
    add_output(p, "measurement store to write (zarr folder)")


def run(args):
    layout = SampleLayout.on_board(args.texels, args.pitch_mm, args.squares, args.square_mm)
    calibration = load_calibration(args.calibration)
    kwargs = dict(flat_session_dir=args.flat_session, flat_radiance=args.flat_radiance, overwrite=args.overwrite)
    if args.scheduler:
        with connect(args.scheduler) as client:
            result = assemble_session(args.session, calibration, layout, args.out, client=client, **kwargs)
    else:
        result = assemble_session(args.session, calibration, layout, args.out, **kwargs)
    rows, cols = args.texels
    summary = (
        f"wrote {args.out}: {result['views']} views x {result['lights']} lights, {cols}x{rows} texels of "
        f"{args.pitch_mm:g} mm; {result['invalid_texels']} texels saturated or outside a photo"
    )
    return result, summary
