"""Benchmark: compress a measurement larger than 8 GB with bounded memory.

Renders a simulated material (default 1088x1088 texels at dome1-25, 8.9 GB of
float32 radiance), then compresses it with k = 64 (randomized, streaming) in
a child process and reports wall time and peak resident memory (target:
at most 2 GB), and the ABRDF error on a region against the measurement.
Usage: python benchmarks/compress_large.py [--out DIR] [--size 1088x1088] [--keep]
"""

import argparse
import shutil
import sys
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import du_bytes, machine, run_btfdome, scratch_folder, table  # noqa: E402

TARGET_RSS_MB = 2048.0


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--size", default="1088x1088")
    ap.add_argument("--sampling", default="dome1-25")
    ap.add_argument("--keep", action="store_true", help="keep the measurement and BTF")
    args = ap.parse_args()
    scratch = scratch_folder(args.out)
    m, b = scratch / "large.zarr", scratch / "large.btf"
    render_s, render_rss, made = run_btfdome(
        "material", "--family", "wood", "--size", args.size, "--sampling", args.sampling, "--out", m, "--overwrite"
    )
    n = made["views"] * made["lights"]
    w, h = made["size"]
    raw_gb = n * w * h * 3 * 4 / 1e9
    comp_s, comp_rss, stats = run_btfdome("compress", m, "--components", 64, "--out", b, "--overwrite")
    eval_s, _, ev = run_btfdome("evaluate", b, "--reference", m, "--region", "512,512,128,128")
    rows = [
        ["material (render + write)", f"{render_s:.0f}", f"{render_rss:.0f}", ""],
        [
            f"compress k=64 ({stats['method']}, {stats['passes']} passes)",
            f"{comp_s:.0f}",
            f"{comp_rss:.0f}",
            "yes" if comp_rss <= TARGET_RSS_MB else "NO",
        ],
        ["evaluate 128x128 region", f"{eval_s:.1f}", "", ""],
    ]
    print(f"compress_large, {date.today()}, {machine()}")
    print(
        f"measurement: wood {w}x{h}, {args.sampling} ({n} pairs), {raw_gb:.2f} GB float32, "
        f"{du_bytes(m) / 1e9:.2f} GB on disk; ABRDF RMSE on the region {ev['abrdf_rmse']:.4g} "
        f"({100 * ev['relative']:.2f}% of signal)"
    )
    print(table(["step", "seconds", "peak RSS MB", f"<= {TARGET_RSS_MB:.0f} MB"], rows))
    if not args.keep:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
