from acquisition.measurement import Measurement
from pipeline.commands.common import add_output, seed
from synthesis.constraints import EXTRACT_KINDS, extract_constraints, write_constraint_set

HELP = "extract an ideal constraint set from a full measurement of the large sample (as the paper's experiments)"
EXAMPLES = """examples:
  btfdome constraints wood512.zarr --kind top --out top/
  btfdome constraints wood512.zarr --kind random10 --seed 3 --out random10/
  btfdome constraints wood512.zarr --kind mean --out mean/ --json

kinds: top (top view, top light); random10 (top plus 9 random view/light pairs);
mean (mean over all lights at the top view, the paper's Eq. 10)."""


def add_arguments(p):
    p.add_argument("measurement", help="measurement of the whole large sample (zarr folder)")
    p.add_argument("--kind", required=True, choices=EXTRACT_KINDS, help="which constraint set")
    p.add_argument("--seed", type=seed, default=0, help="seed for the random pairs (default 0)")
    add_output(p, "constraint-set folder to write")


def run(args):
    cset = extract_constraints(Measurement(args.measurement), args.kind, seed=args.seed)
    write_constraint_set(args.out, cset, overwrite=args.overwrite)
    described = [c.describe() for c in cset.constraints]
    h, w = cset.size
    return (
        {"out": args.out, "kind": args.kind, "size": [w, h], "constraints": described},
        f"wrote {args.out}: {len(described)} constraint(s) on {w}x{h} texels: " + "; ".join(described),
    )
