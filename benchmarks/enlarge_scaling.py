"""Benchmark: how `btfdome enlarge --stages full` scales with the output size, optionally against older code.

One 256x256 sample (k = 64, the centre of a simulated wood measurement at
dome1-13) enlarged with random10 constraints to 512x512 and to 1024x1024
(each output size has its own simulated truth for the constraints). Each
result's average ABRDF RMSE against that truth is reported.
Targets: 512x512 in at most 60 s and 4 GB peak (issue 3); with `--compare`,
512x512 in at most half the reference's time with the same ABRDF RMSE
within 2%, and 1024x1024 within 4.2 times the 512x512 time (issue 16).

`--compare REF` (a git commit): REF is checked out into a temporary git
worktree and its `btfdome enlarge` runs, in a child process importing REF's
packages (with this environment's installed libraries), on the same inputs
right after this tree's: both side by side in one run. Inputs (truth,
sample, constraints) are made by this tree's code.
Usage: python benchmarks/enlarge_scaling.py [--sizes 512,1024] [--compare REF]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import _CHILD, machine, run_btfdome, scratch_folder, table  # noqa: E402

SAMPLE = 256
ROOT = Path(__file__).resolve().parent.parent
#: The child prints where `synthesis` came from, so that the run shows which code it measured.
_WHERE = "import synthesis, sys; print('SYNTHESIS_AT', synthesis.__file__, file=sys.stderr)\n"


def run_enlarge(code_root, args):
    """`btfdome enlarge ARGS --json` with the packages of `code_root` first on the path:
    (seconds, peak RSS MB, result dict)."""
    env = {**os.environ, "BTFDOME_PROGRESS": "0", "PYTHONPATH": str(code_root)}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _WHERE + _CHILD, "enlarge", *map(str, args), "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=code_root,
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"enlarge ({code_root}) failed:\n{proc.stderr}")
    lines = proc.stderr.splitlines()
    peak_kb = [int(line.split()[1]) for line in lines if line.startswith("PEAK_RSS_KB")][0]
    where = [line.split(maxsplit=1)[1] for line in lines if line.startswith("SYNTHESIS_AT")][0]
    if not Path(where).resolve().is_relative_to(Path(code_root).resolve()):
        raise SystemExit(f"the child imported {where}, not the code under {code_root}")
    return seconds, peak_kb / 1024.0, json.loads(proc.stdout)


def checkout(ref, folder):
    """`ref` checked out (detached) into a new git worktree at `folder`; returns its full commit."""
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{ref}^{{commit}}"], capture_output=True, text=True
    )
    if commit.returncode != 0:
        raise SystemExit(f"--compare: '{ref}' is not a commit of {ROOT}")
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(folder), commit.stdout.strip()],
        check=True,
        capture_output=True,
    )
    return commit.stdout.strip()


def make_inputs(d, n, at):
    """Truth (n x n), the 256x256 sample at `at` compressed at k = 64, random10 constraints, in `d`."""
    run_btfdome(
        "material", "--family", "wood", "--size", f"{n}x{n}", "--sampling", "dome1-13", "--out", d / "truth.zarr"
    )
    run_btfdome(
        "compress",
        d / "truth.zarr",
        "--components",
        64,
        "--region",
        f"{at},{at},{SAMPLE},{SAMPLE}",
        "--out",
        d / "sample.btf",
    )
    run_btfdome("constraints", d / "truth.zarr", "--kind", "random10", "--seed", 1, "--out", d / "c")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="512,1024")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--compare", metavar="REF", default=None, help="a git commit to run side by side with this tree")
    args = ap.parse_args()
    from acquisition.measurement import Measurement
    from synthesis.btf import CompressedBTF
    from synthesis.evaluate import abrdf_rmse

    scratch = scratch_folder(args.out)
    codes = [("this tree", ROOT)]
    ref_tree = None
    if args.compare:
        ref_tree = Path(tempfile.mkdtemp(prefix="btfdome-ref-")) / "ref"
        codes.append((checkout(args.compare, ref_tree)[:10], ref_tree))
    rows, first = [], {}
    try:
        for n in (int(v) for v in args.sizes.split(",")):
            d = scratch / str(n)
            shutil.rmtree(d, ignore_errors=True)
            d.mkdir(parents=True)
            at = (n - SAMPLE) // 2
            make_inputs(d, n, at)
            truth = Measurement(d / "truth.zarr")
            base = None
            for name, root in codes:
                out = d / f"r-{len(rows)}.btf"
                seconds, rss, r = run_enlarge(
                    root,
                    [d / "sample.btf", d / "c", "--size", f"{n}x{n}", "--sample-at", f"{at},{at}"]
                    + ["--stages", "full", "--out", out],
                )
                rmse = abrdf_rmse(CompressedBTF(out), truth, progress=False)["abrdf_rmse"]
                base = base or (seconds, rmse)
                first.setdefault(name, seconds)
                rows.append(
                    [
                        f"{n}x{n}",
                        name,
                        f"{seconds:.1f}",
                        f"{rss:.0f}",
                        f"{seconds / first[name]:.2f}",
                        f"{seconds / base[0]:.2f}",
                        f"{rmse:.5f}",
                        f"{100 * (rmse / base[1] - 1):+.2f}%",
                        str(len(r["round_changes"])),
                        r["backend"],
                    ]
                )
                print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
                shutil.rmtree(out, ignore_errors=True)
            shutil.rmtree(d, ignore_errors=True)
    finally:
        if ref_tree is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(ref_tree)], check=False)
            shutil.rmtree(ref_tree.parent, ignore_errors=True)
    print(f"enlarge_scaling, {date.today()}, {machine()}; sample {SAMPLE}x{SAMPLE}, k=64, random10, full")
    print(
        table(
            [
                "output",
                "code",
                "seconds",
                "peak RSS MB",
                "x first size",
                "x this tree",
                "ABRDF RMSE",
                "RMSE vs this tree",
                "rounds",
                "backend",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    main()
