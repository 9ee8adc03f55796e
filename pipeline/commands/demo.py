from pipeline.demo import DEMO_SIZES, run_demo
from simulators.materials import FAMILIES

HELP = "run the pipeline's stages on a simulated material and write renders and a summary"
EXAMPLES = """examples:
  btfdome demo --out demo-out
  btfdome demo --out demo-out --family carpet --size paper --json

Writes DIR/summary.json, DIR/renders.png (measurement | compressed | 10x difference,
at top, grazing (60 degree) and oblique light) and DIR/materials.png (every family, top and grazing light)."""


def add_arguments(p):
    p.add_argument("--out", required=True, help="folder for the demo's outputs (created; its demo files are replaced)")
    p.add_argument("--family", choices=list(FAMILIES), default="wood", help="material family (default wood)")
    p.add_argument("--size", choices=list(DEMO_SIZES), default="small", help="small (128x128) or paper (256x256)")


def run(args):
    s = run_demo(args.out, args.family, args.size)
    return s, (f"demo: {s['family']} {s['size'][1]}x{s['size'][0]}, k = {s['components']}: ABRDF RMSE "
               f"{s['abrdf_rmse']:.4g} ({100 * s['relative_error']:.2f}% of signal)\n"
               f"report files in {args.out}: summary.json, renders.png, materials.png")
