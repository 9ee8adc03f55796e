from pipeline.commands.common import add_output
from synthesis.btf import CompressedBTF
from synthesis.ubo2014 import DTYPES, export_ubo2014

HELP = "export a compressed BTF to another format (Bonn UBO2014 DFMF)"
EXAMPLES = """examples:
  btfdome export wood.btf --format ubo2014 --out WOOD.btf
  btfdome export wood.btf --format ubo2014 --dtype single --out WOOD.btf --json

The UBO2014 file uses colour model 12 (log RGB): our factors are written
per channel exactly, up to the float precision chosen with --dtype. Readers
that assume eps = 1e-5 see the radiance plus (eps - 1e-5); `btfdome import`
reads our eps back from the file."""

FORMATS = ("ubo2014",)


def add_arguments(p):
    p.add_argument("btf", help="compressed BTF store (zarr folder)")
    p.add_argument("--format", choices=FORMATS, default="ubo2014", help="file format to write (default ubo2014)")
    p.add_argument(
        "--dtype",
        choices=tuple(DTYPES),
        default="half",
        help="float precision of the factors: half (as the Bonn database) or single",
    )
    add_output(p, "file to write")


def run(args):
    stats = export_ubo2014(CompressedBTF(args.btf), args.out, dtype=args.dtype, overwrite=args.overwrite)
    result = {"out": args.out, "format": args.format, **stats}
    return result, (
        f"wrote {args.out}: UBO2014 DFMF, colour model 12 (log RGB), k = {stats['components']}, "
        f"{stats['dtype']} floats, {stats['bytes'] / 1e6:.1f} MB"
    )
