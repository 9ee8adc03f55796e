"""Benchmark: exact nearest-neighbour search (the E-step of Texture Optimization): BLAS, k-d tree, OpenCL.

Sizes are those of one finest-level E-step: 64,009 output patches of a
512x512 result (spacing 2) against 61,009 candidates of a 256x256 sample,
24 PCA dimensions; a smaller case too. Vectors are Gaussian, either with
equal variances (`flat`, the k-d tree's worst case) or with standard
deviations falling as 0.8^i over the dimensions (`pca`, like PCA-reduced
patch vectors). Every OpenCL device found is timed.
Usage: python benchmarks/nearest.py
"""

import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, table  # noqa: E402
from synthesis.nearest import nearest_kdtree, nearest_numpy  # noqa: E402
from synthesis.opencl import OpenCLNearest  # noqa: E402

CASES = ((16384, 15625, 24), (64009, 61009, 24))
SPECTRA = {"flat": 1.0, "pca": 0.8}


def _devices():
    import pyopencl as cl

    return [d for p in cl.get_platforms() for d in p.get_devices()]


def main():
    rng = np.random.default_rng(0)
    searches = [("numpy (BLAS)", nearest_numpy), ("k-d tree", nearest_kdtree)] + [
        (f"opencl {d.name.strip()}", OpenCLNearest(d)) for d in _devices()
    ]
    rows = []
    for (n_q, n_c, d), spectrum in ((case, s) for case in CASES for s in SPECTRA):
        scale = SPECTRA[spectrum] ** np.arange(d)
        q = (rng.normal(size=(n_q, d)) * scale).astype(np.float32)
        c = (rng.normal(size=(n_c, d)) * scale).astype(np.float32)
        ref = None
        for name, search in searches:
            search(q[:64], c)
            start = time.perf_counter()
            idx, _ = search(q, c)
            seconds = time.perf_counter() - start
            ref = idx if ref is None else ref
            rows.append(
                [
                    f"{n_q} x {n_c} x {d}, {spectrum}",
                    name,
                    f"{seconds:.2f}",
                    f"{1e6 * seconds / n_q:.1f}",
                    f"{np.mean(idx == ref):.4f}",
                ]
            )
    print(f"nearest, {date.today()}, {machine()}")
    print(table(["queries x candidates x dims", "backend", "seconds", "us per query", "same index as numpy"], rows))


if __name__ == "__main__":
    main()
