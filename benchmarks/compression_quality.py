"""Benchmark: ABRDF RMSE of compressed simulated materials against their measurement, by k.

Every family at 128x128 texels, dome1-13 (169 pairs) and dome1-25 (625 pairs),
1% sensor noise; k = 1, 4, 16, 64. The relative error is the average ABRDF
RMSE over the average ABRDF RMS of the measurement (its signal).
Usage: python benchmarks/compression_quality.py [--size 128x128]
"""

import argparse
import sys
import tempfile
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, run_btfdome, table  # noqa: E402

COMPONENTS = (1, 4, 16, 64)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", default="128x128")
    ap.add_argument("--samplings", default="dome1-13,dome1-25")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="btfdome-bench-") as tmp:
        for sampling in args.samplings.split(","):
            for family in ("wood", "leather", "carpet"):
                m = Path(tmp) / f"{family}-{sampling}.zarr"
                run_btfdome("material", "--family", family, "--size", args.size, "--sampling", sampling, "--out", m)
                cells = []
                for k in COMPONENTS:
                    b = Path(tmp) / f"{family}-{sampling}-k{k}.btf"
                    _, _, c = run_btfdome("compress", m, "--components", k, "--out", b)
                    _, _, e = run_btfdome("evaluate", b, "--reference", m)
                    cells.append(f"{e['abrdf_rmse']:.4f} ({100 * e['relative']:.2f}%)")
                rows.append([family, sampling, f"{e['reference_rms']:.4f}", c["method"]] + cells)
    print(f"compression_quality, {date.today()}, {machine()}, size {args.size}")
    print(table(["family", "sampling", "signal (ABRDF RMS)", "method at k=64"] + [f"k={k}" for k in COMPONENTS], rows))


if __name__ == "__main__":
    main()
