from pipeline.commands.common import seed
from pipeline.demo import DEFAULT_DEMO_SIZE, DEMO_SIZES, run_demo
from simulators.materials import FAMILIES

INTERRUPTED = "the finished stages and verified shots are kept; run the same command again to go on"
HELP = "run the whole pipeline on the simulated dome and write a report"
EXAMPLES = """examples:
  btfdome demo --out demo-out
  btfdome demo --out demo-out --family carpet --size small --json
  btfdome demo --out demo-out --force enlarge     # redo enlarge and what follows

Stages: render the ground truth; flat field, capture (over a pseudo-terminal), calibration from the
holder's markers, assembly and compression of the measured sample on the simulated dome; photos of the
whole sample from outside the dome (top and nine random view/light pairs) and their rectification;
enlargement; evaluation against the truth. Writes DIR/report.html (with its PNG files) and
DIR/summary.json. Killed or interrupted? Run the same command again: it resumes.
Sizes: tiny (64x64 from 32x32, one exposure), small (128x128 from 64x64, 3 brackets),
paper (256x256 from 128x128, 2 brackets, as the paper's Fig. 3c; the default, about 4.5 minutes on 2 cores)."""


def add_arguments(p):
    p.add_argument(
        "--out",
        required=True,
        help="folder for the demo: new, empty, or one that holds a demo of the same --family, --size and --seed "
        "(resumed); anything else is refused",
    )
    p.add_argument("--family", choices=list(FAMILIES), default="wood", help="material family (default wood)")
    p.add_argument(
        "--size",
        choices=list(DEMO_SIZES),
        default=DEFAULT_DEMO_SIZE,
        help=f"{', '.join(DEMO_SIZES)} (default {DEFAULT_DEMO_SIZE})",
    )
    p.add_argument("--seed", type=seed, default=1, help="seed of the material and the photos (default 1)")
    p.add_argument("--force", metavar="STAGE", help="redo this stage of the run and every stage after it")


def run(args):
    s = run_demo(args.out, args.family, args.size, args.seed, force=args.force)
    e = s["errors"]
    lines = [f"demo: {s['family']}, {s['size']}: ABRDF RMSE against the truth (E_ref {s['E_ref']:.5f})"]
    lines += [
        f"  {m:10s} {e[m]['abrdf_rmse']:.5f} ({e[m]['abrdf_rmse'] / s['E_ref']:.2f} x E_ref), blur {e[m]['blur']:.3f}"
        for m in e
    ]
    lines.append(f"report: {s['report']}")
    return s, "\n".join(lines)
