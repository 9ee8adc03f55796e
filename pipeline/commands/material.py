from btfcore.directions import sampling, sampling_names
from pipeline.commands.common import add_output, seed, size_type
from simulators.materials import DEFAULT_NOISE, FAMILIES, render_measurement

HELP = "render a simulated measurement of a procedural material"
EXAMPLES = """examples:
  btfdome material --family wood --size 512x512 --sampling dome1-25 --seed 1 --out wood.zarr
  btfdome material --family carpet --size 128x128 --sampling dome1-13 --out carpet.zarr --json

samplings: """ + "; ".join(f"{k}: {v}" for k, v in sampling_names().items())


def add_arguments(p):
    p.add_argument("--family", required=True, choices=list(FAMILIES), help="material family")
    p.add_argument("--size", required=True, type=size_type, help="WIDTHxHEIGHT in texels")
    p.add_argument("--sampling", default="dome1-13", help="view and light sampling (default dome1-13)")
    p.add_argument("--seed", type=seed, default=1, help="random seed (default 1)")
    p.add_argument(
        "--noise", type=float, default=DEFAULT_NOISE, help=f"relative sensor noise (default {DEFAULT_NOISE})"
    )
    add_output(p, "measurement store to write (zarr folder)")


def run(args):
    dirs = sampling(args.sampling).directions
    render_measurement(
        args.family,
        args.size,
        dirs,
        dirs,
        args.out,
        seed=args.seed,
        noise=args.noise,
        sampling_name=args.sampling,
        overwrite=args.overwrite,
    )
    h, w = args.size
    result = {"out": args.out, "family": args.family, "size": [w, h], "views": len(dirs), "lights": len(dirs)}
    return result, f"wrote {args.out}: {args.family}, {w}x{h} texels, {len(dirs)} views x {len(dirs)} lights"
