from pipeline.commands.common import add_output
from synthesis.btf import CompressedBTF
from synthesis.distributed import connect
from synthesis.reconstruct import reconstruct

HELP = "reconstruct every image of a compressed BTF at full resolution as a measurement"
EXAMPLES = """examples:
  btfdome reconstruct result.btf --out result.zarr
  btfdome reconstruct result.btf --scheduler tcp://10.0.0.5:8786 --out /shared/result.zarr

One task per view and texel tile (all lights of the view over the tile); with --scheduler they run on a
dask.distributed cluster whose workers read the BTF at the same path."""


def add_arguments(p):
    p.add_argument("btf", help="compressed BTF")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler (default: local threads)")
    add_output(p, "measurement store to write (zarr folder)")


def run(args):
    btf = CompressedBTF(args.btf)
    if args.scheduler:
        with connect(args.scheduler) as client:
            result = reconstruct(btf, args.out, client=client, overwrite=args.overwrite)
    else:
        result = reconstruct(btf, args.out, overwrite=args.overwrite)
    return result, (
        f"wrote {args.out}: {result['views']} views x {result['lights']} lights, "
        f"{btf.width}x{btf.height} texels ({result['executor']})"
    )
