"""Benchmark: how `btfdome enlarge --stages full` scales with the output size.

One 256x256 sample (k = 64, the centre of a simulated wood measurement at
dome1-13) enlarged with random10 constraints to 512x512 and to 1024x1024
(each output size has its own simulated truth for the constraints).
Target (issue 3): 512x512 in at most 60 s and 4 GB peak; 1024x1024 in at
most 4.5 times the 512x512 time.
Usage: python benchmarks/enlarge_scaling.py [--sizes 512,1024]
"""

import argparse
import shutil
import sys
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, run_btfdome, scratch_folder, table  # noqa: E402

SAMPLE = 256


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="512,1024")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args()
    scratch = scratch_folder(args.out)
    rows, first = [], None
    for n in (int(v) for v in args.sizes.split(",")):
        d = scratch / str(n)
        d.mkdir(exist_ok=True)
        at = (n - SAMPLE) // 2
        run_btfdome(
            "material",
            "--family",
            "wood",
            "--size",
            f"{n}x{n}",
            "--sampling",
            "dome1-13",
            "--out",
            d / "truth.zarr",
            "--overwrite",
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
            "--overwrite",
        )
        run_btfdome("constraints", d / "truth.zarr", "--kind", "random10", "--seed", 1, "--out", d / "c", "--overwrite")
        seconds, rss, r = run_btfdome(
            "enlarge",
            d / "sample.btf",
            d / "c",
            "--size",
            f"{n}x{n}",
            "--sample-at",
            f"{at},{at}",
            "--stages",
            "full",
            "--out",
            d / "r.btf",
            "--overwrite",
        )
        first = first or seconds
        rows.append(
            [
                f"{n}x{n}",
                f"{seconds:.1f}",
                f"{rss:.0f}",
                f"{seconds / first:.2f}",
                str(len(r["round_changes"])),
                r["backend"],
            ]
        )
        shutil.rmtree(d, ignore_errors=True)
    print(f"enlarge_scaling, {date.today()}, {machine()}; sample {SAMPLE}x{SAMPLE}, k=64, random10, full")
    print(table(["output", "seconds", "peak RSS MB", "x first size", "rounds", "backend"], rows))


if __name__ == "__main__":
    main()
