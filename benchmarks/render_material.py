"""Benchmark: render simulated 512x512 materials at 25 x 25 direction pairs (dome1-25) into a measurement.

Target (issue 2): at most 60 s on 2 cores, writing included.
Usage: python benchmarks/render_material.py [--out DIR] [--size 512x512]
"""

import argparse
import shutil
import sys
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import du_bytes, machine, run_btfdome, scratch_folder, table  # noqa: E402

TARGET_SECONDS = 60.0


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--size", default="512x512")
    ap.add_argument("--families", default="wood,leather,carpet")
    args = ap.parse_args()
    scratch = scratch_folder(args.out)
    rows = []
    for family in args.families.split(","):
        out = scratch / f"{family}.zarr"
        seconds, rss, _ = run_btfdome(
            "material",
            "--family",
            family,
            "--size",
            args.size,
            "--sampling",
            "dome1-25",
            "--seed",
            1,
            "--out",
            out,
            "--overwrite",
        )
        rows.append(
            [
                family,
                args.size,
                "25 x 25",
                f"{seconds:.1f}",
                f"{rss:.0f}",
                f"{du_bytes(out) / 1e9:.2f}",
                "yes" if seconds <= TARGET_SECONDS else "NO",
            ]
        )
        shutil.rmtree(out)
    print(f"render_material, {date.today()}, {machine()}")
    print(
        table(["family", "size", "pairs", "seconds", "peak RSS MB", "on disk GB", f"<= {TARGET_SECONDS:.0f} s"], rows)
    )


if __name__ == "__main__":
    main()
