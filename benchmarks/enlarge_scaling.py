"""Benchmark: how `btfdome enlarge --stages full` scales with the output size, optionally against older code.

One 256x256 sample (k = 64, the centre of a simulated wood measurement at
dome1-13) enlarged with random10 constraints (`--kind`) to 512x512 and to 1024x1024
(each output size has its own simulated truth for the constraints). Each
result's average ABRDF RMSE against that truth is reported.
Targets: 512x512 in at most 60 s and 4 GB peak (issue 3); with `--compare`,
512x512 in at most half the reference's time with the same ABRDF RMSE
within 2%, and 1024x1024 within 4.2 times the 512x512 time (issue 16).

`--compare REF` (a git commit): REF is checked out into a temporary git
worktree and its `btfdome enlarge` runs, in a child process importing REF's
packages (with this environment's installed libraries), on the same inputs
right before this tree's: both side by side in one run. Inputs (truth,
sample, constraints) are made by this tree's code.

`--tile 0,512` runs every size in memory (0; not above TRUTH_MAX) and in
tiles of 512 (issue 16, point 5: the tiled and in-memory results agree
within 1% in ABRDF RMSE, "RMSE vs first row"; 4096x4096 from a 512x512
sample within 6 GB, "tree peak MB", the resident memory of the enlarge
process and its children sampled every TREE_INTERVAL_S; in at most 1.1
times the 1024x1024 tiled time per texel, "s/texel x first tiled"), e.g.
`--sizes 1024,4096 --sample 512 --tile 0,512`. `--sample 512` measures
from a 512x512 sample.
Above TRUTH_MAX texels a side no truth is rendered (4096x4096 x 169 pairs
would be 34 GB, and rendering even its 10 constraint images takes an hour
on a loaded 2-core machine): the BASE x BASE inputs are grown by repeating
every constraint image periodically around them (the sample stays at the
centre, on its own photographs), and no ABRDF RMSE is given; such a size
measures memory and time only. Periodic, not mirrored: a mirrored photograph
under an oblique light is lit from the mirrored direction (shadows and
highlights on the wrong side), an appearance no sample patch has, and the
exact search slows down with the distance to the nearest patch (measured in
docs/benchmarks.md: such tiles 1.5 to 2.3 times slower). The copies' seams are the
only texels unlike the material.
Usage: python benchmarks/enlarge_scaling.py [--sizes 512,1024] [--sample 256] [--tile auto] [--compare REF]
       [--kind random10|top|...]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import _CHILD, compress_sample, machine, run_btfdome, scratch_folder, table, trees_to_compare  # noqa: E402
from acquisition.measurement import Measurement  # noqa: E402

SAMPLE = 256
#: Largest output side with a rendered truth (1024: 169 images of 12 MB).
TRUTH_MAX = 2048
#: Above TRUTH_MAX, the inputs are those of this output side repeated periodically.
BASE = 1024
FAMILY = "wood"
ROOT = Path(__file__).resolve().parent.parent
#: Seconds between two samples of the child's process tree's resident memory (long runs: a few per second).
TREE_INTERVAL_S = 0.2
#: The child prints where `synthesis` came from, so that the run shows which code it measured.
_WHERE = "import synthesis, sys; print('SYNTHESIS_AT', synthesis.__file__, file=sys.stderr)\n"


def run_enlarge(code_root, args):
    """`btfdome enlarge ARGS --json` with the packages of `code_root` first on the path:
    (seconds, CPU seconds of the child (user + system: a loaded machine's wall time is several times its
    own), peak RSS MB of the child, peak RSS MB of its process tree sampled, result dict)."""
    from btfcore.memory import PeakMemory

    env = {**os.environ, "BTFDOME_PROGRESS": "0", "PYTHONPATH": str(code_root)}
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", _WHERE + _CHILD, "enlarge", *map(str, args), "--json"],
            stdout=out,
            stderr=err,
            text=True,
            env=env,
            cwd=code_root,
        )
        with PeakMemory(proc.pid, interval_s=TREE_INTERVAL_S) as tree:
            _, status, usage = os.wait4(proc.pid, 0)
        seconds = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise SystemExit(f"enlarge ({code_root}) failed:\n{stderr}")
    lines = stderr.splitlines()
    peak_kb = [int(line.split()[1]) for line in lines if line.startswith("PEAK_RSS_KB")][0]
    where = [line.split(maxsplit=1)[1] for line in lines if line.startswith("SYNTHESIS_AT")][0]
    if not Path(where).resolve().is_relative_to(Path(code_root).resolve()):
        raise SystemExit(f"the child imported {where}, not the code under {code_root}")
    return seconds, usage.ru_utime + usage.ru_stime, peak_kb / 1024.0, tree.peak_mb, json.loads(stdout)


def make_inputs(d, n, at, sample, kind):
    """Truth (n x n), the sample x sample sample at `at` compressed at k = 64, `kind` constraints, in `d`."""
    if n > TRUTH_MAX:
        return make_inputs_without_truth(d, n, at, sample, kind)
    run_btfdome(
        "material", "--family", FAMILY, "--size", f"{n}x{n}", "--sampling", "dome1-13", "--out", d / "truth.zarr"
    )
    compress_sample(d, at, sample)
    run_btfdome("constraints", d / "truth.zarr", "--kind", kind, "--seed", 1, "--out", d / "c")


def make_inputs_without_truth(d, n, at, sample, kind):
    """The inputs of a BASE x BASE output (made in `d`'s sibling folder BASE-kind, or kept there from an earlier
    run with --keep) grown to n x n: every constraint image repeated periodically (numpy's wrap padding)
    so that the BASE image, with the sample in its centre, lies at the centre; the sample is BASE's."""
    from synthesis.constraints import ConstraintSet, read_constraint_set, write_constraint_set

    base = d.parent / f"{BASE}-{kind}"
    base_at = (BASE - sample) // 2
    if not (base / "sample.btf").exists():
        shutil.rmtree(base, ignore_errors=True)
        base.mkdir(parents=True)
        make_inputs(base, BASE, base_at, sample, kind)
    small = read_constraint_set(base / "c")
    before, after = at - base_at, n - BASE - (at - base_at)
    grown = (
        replace(c, image=np.pad(c.image, ((before, after), (before, after), (0, 0)), mode="wrap"))
        for c in small.constraints
    )
    write_constraint_set(d / "c", ConstraintSet((n, n), grown, small.provenance))
    shutil.copytree(base / "sample.btf", d / "sample.btf")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="512,1024")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--compare", metavar="REF", default=None, help="a git commit to run side by side with this tree")
    ap.add_argument("--sample", type=int, default=SAMPLE, help=f"sample side in texels (default {SAMPLE})")
    ap.add_argument("--tile", default=None, help="btfdome enlarge --tile values to run, e.g. 0,512 (default: its own)")
    ap.add_argument("--scheduler", default=None, help="btfdome enlarge --scheduler for tiled runs")
    ap.add_argument("--kind", default="random10", help="constraint set (btfdome constraints --kind)")
    ap.add_argument("--keep", action="store_true", help="keep the inputs (in --out) for another run")
    args = ap.parse_args()
    from synthesis.btf import CompressedBTF
    from synthesis.evaluate import abrdf_rmse

    scratch = scratch_folder(args.out)
    tiles = [None] if args.tile is None else args.tile.split(",")
    rows, first, per_texel = [], {}, {}
    with trees_to_compare(ROOT, args.compare, "btfdome-ref-") as codes:
        for n in (int(v) for v in args.sizes.split(",")):
            d = scratch / f"{n}-{args.kind}"
            at = (n - args.sample) // 2
            if not (args.keep and (d / "sample.btf").exists()):
                shutil.rmtree(d, ignore_errors=True)
                d.mkdir(parents=True)
                make_inputs(d, n, at, args.sample, args.kind)
            truth = Measurement(d / "truth.zarr") if (d / "truth.zarr").exists() else None
            base = None
            for name, root in codes:
                for tile in tiles:
                    if tile == "0" and n > TRUTH_MAX:
                        continue  # the whole output in memory: beyond the machine (docs/method.md)
                    out = d / f"r-{len(rows)}.btf"
                    options = [] if tile is None else ["--tile", tile]
                    if args.scheduler and tile not in (None, "0"):
                        options += ["--scheduler", args.scheduler]
                    seconds, cpu, rss, tree_mb, r = run_enlarge(
                        root,
                        [d / "sample.btf", d / "c", "--size", f"{n}x{n}", "--sample-at", f"{at},{at}"]
                        + ["--stages", "full", "--out", out, *options],
                    )
                    rmse = abrdf_rmse(CompressedBTF(out), truth, progress=False)["abrdf_rmse"] if truth else None
                    base = base or (seconds, rmse)
                    first.setdefault(name, seconds)
                    if r.get("tile"):  # codes before the tiles have no such key
                        per_texel.setdefault(name, (seconds / (n * n), cpu / (n * n)))
                    rows.append(
                        [
                            f"{n}x{n}",
                            name,
                            "default" if tile is None else str(r.get("tile", tile)),
                            f"{seconds:.1f}",
                            f"{cpu:.1f}",
                            f"{rss:.0f}",
                            f"{tree_mb:.0f}",
                            f"{seconds / first[name]:.2f}",
                            (
                                ", ".join(f"{v / (n * n) / b:.2f}" for v, b in zip((seconds, cpu), per_texel[name]))
                                if name in per_texel
                                else "-"
                            ),
                            f"{seconds / base[0]:.2f}",
                            "-" if rmse is None else f"{rmse:.5f}",
                            "-" if rmse is None or base[1] is None else f"{100 * (rmse / base[1] - 1):+.2f}%",
                            str(len(r["round_changes"])),
                            r["backend"],
                        ]
                    )
                    print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
                    shutil.rmtree(out, ignore_errors=True)
            if not args.keep:
                shutil.rmtree(d, ignore_errors=True)
    print(
        f"enlarge_scaling, {date.today()}, {machine()}, load average {os.getloadavg()[0]:.1f}; "
        f"sample {args.sample}x{args.sample}, k=64, {args.kind}, full"
    )
    print(
        table(
            [
                "output",
                "code",
                "tile",
                "seconds",
                "CPU s",
                "peak RSS MB",
                "tree peak MB",
                "x first size",
                "s/texel x first tiled (wall, CPU)",
                "x first row",
                "ABRDF RMSE",
                "RMSE vs first row",
                "rounds",
                "backend",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    main()
