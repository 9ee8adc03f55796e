"""Benchmark: the nearest-neighbour correction's search (`synthesis.correction`), per output texel.

Applying the correction searches every free texel's features (9 (m + LEADING) float32 dimensions) among
the border's texels, at most MAX_CANDIDATES of them: `k_nearest_numpy` (blocked BLAS products and an
argpartition per block, on every core). Timed on seeded random features at the sizes of a 256x256 sample's
border (28,672 texels: capped to 7,168, every 4th) and of the cap (8,192), against `nearest_numpy` (Texture
Optimization's one-nearest search, an argmin per block) on the same inputs, for one photograph (top, m = 3)
and ten (random10, m = 30), in all 9 (m + LEADING) dimensions and in as many principal components as
VARIANCE_KEPT and 95% kept on the design rows (PRINCIPAL, docs/benchmarks.md). The cost does not depend on
the data: random features time it as real ones.
Usage: python benchmarks/correction_search.py [--queries 196608] [--repeat 3]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, table  # noqa: E402
from synthesis.correction import LEADING, MAX_CANDIDATES, NEIGHBOUR_GRID  # noqa: E402
from synthesis.nearest import k_nearest_numpy, nearest_numpy  # noqa: E402

#: Principal components the search ran in on the design rows (128 in 256, eighteenth session): the middle of
#: their range at VARIANCE_KEPT = 0.99 (top 71-86, random10 156-226) and at 0.95 (47-60, 98-143).
PRINCIPAL = {"top": (80, 52), "random10": (190, 120)}


def best_of(repeat, f):
    """The least wall time of `repeat` calls of f (s)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--queries", type=int, default=512 * 512 - 256 * 256, help="free texels (a 512x512 output)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for name, m in (("top", 3), ("random10", 30)):
        full = 9 * (m + LEADING)
        for d, candidates in (
            (full, 28672 // 4),
            (full, MAX_CANDIDATES),
            *((d, MAX_CANDIDATES) for d in PRINCIPAL[name]),
        ):
            q = rng.normal(size=(args.queries, d)).astype(np.float32)
            c = rng.normal(size=(candidates, d)).astype(np.float32)
            k = best_of(args.repeat, lambda q=q, c=c: k_nearest_numpy(q, c, max(NEIGHBOUR_GRID)))
            one = best_of(args.repeat, lambda q=q, c=c: nearest_numpy(q, c))
            rows.append(
                [
                    name,
                    str(d),
                    f"{candidates:,}",
                    f"{k:.2f}",
                    f"{1e6 * k / args.queries:.1f}",
                    f"{one:.2f}",
                    f"{k / one:.2f}",
                ]
            )
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    print(f"correction_search, {machine()}; {args.queries:,} queries, best of {args.repeat}")
    print(
        table(
            [
                "constraints",
                "dimensions",
                "candidates",
                f"{max(NEIGHBOUR_GRID)} nearest s",
                "us a texel",
                "nearest s",
                "ratio",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    main()
