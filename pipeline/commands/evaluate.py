from pipeline.commands.common import region_type
from synthesis.btf import open_source
from synthesis.evaluate import abrdf_rmse

HELP = "average ABRDF RMSE (the paper's Eq. 11) of a BTF against a reference, in linear radiance"
EXAMPLES = """examples:
  btfdome evaluate wood.btf --reference wood.zarr
  btfdome evaluate result.btf --reference wood.zarr --region 0,0,128,128 --json

A BTF compressed from a region of the reference is compared with that region."""


def add_arguments(p):
    p.add_argument("btf", help="compressed BTF (or measurement) to evaluate")
    p.add_argument("--reference", required=True, help="measurement (or BTF) to compare with")
    p.add_argument("--region", type=region_type, help="evaluate only texels x,y,w,h of the BTF")


def run(args):
    r = abrdf_rmse(open_source(args.btf), open_source(args.reference), args.region)
    return r, (
        f"average ABRDF RMSE {r['abrdf_rmse']:.5g} over {r['texels']} texels "
        f"({100 * r['relative']:.2f}% of the reference's ABRDF RMS {r['reference_rms']:.4g})"
    )
