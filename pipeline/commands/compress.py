from acquisition.measurement import Measurement
from pipeline.commands.common import add_output, positive_int, region_type, seed
from synthesis.compress import METHODS, compress
from synthesis.distributed import connect

HELP = "compress a measurement into a compressed BTF (log range reduction + truncated SVD)"
EXAMPLES = """examples:
  btfdome compress wood.zarr --components 64 --out wood.btf
  btfdome compress wood.zarr --components 64 --region 128,128,256,256 --out sample.btf --json
  btfdome compress wood.zarr --scheduler tcp://10.0.0.5:8786 --out wood.btf

With --scheduler, every pass over the data runs as one task per tile on the
dask.distributed cluster (workers must see the measurement under the same path)."""


def add_arguments(p):
    p.add_argument("measurement", help="measurement store (zarr folder)")
    p.add_argument("--components", type=positive_int, default=64, help="number of SVD components k (default 64)")
    p.add_argument("--region", type=region_type, help="compress only texels x,y,w,h")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="auto",
        help="exact (in memory) or randomized (streaming); auto picks by size",
    )
    p.add_argument("--eps", type=float, help="eps of log(value + eps) (default: 1e-3 x mean radiance)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the randomized SVD (default 0)")
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="dask.distributed scheduler to run on (default: local threads)"
    )
    add_output(p, "compressed BTF store to write (zarr folder)")


def run(args):
    m = Measurement(args.measurement)
    options = dict(
        components=args.components,
        region=args.region,
        method=args.method,
        eps=args.eps,
        seed=args.seed,
        overwrite=args.overwrite,
    )
    if args.scheduler:
        with connect(args.scheduler) as client:
            stats = compress(m, args.out, client=client, **options)
    else:
        stats = compress(m, args.out, **options)
    result = {"out": args.out, **stats}
    passes = f"{stats['passes']} pass" + ("" if stats["passes"] == 1 else "es")
    return result, (
        f"wrote {args.out}: k = {stats['components']} ({stats['method']}, {passes}, "
        f"{stats['seconds']:.1f} s), eps = {stats['eps']:.3g}, compression error "
        f"{stats['abrdf_rmse']:.4g} (ABRDF RMSE, linear radiance)"
    )
