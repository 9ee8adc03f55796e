"""Benchmark: exact nearest-neighbour search (the E-step of Texture Optimization): BLAS, k-d tree, OpenCL.

Sizes are those of one finest-level E-step: 64,009 output patches of a
512x512 result (spacing 2) against 61,009 candidates of a 256x256 sample,
24 PCA dimensions; a smaller case too. Vectors are Gaussian, either with
equal variances (`flat`, the k-d tree's worst case) or with standard
deviations falling as 0.8^i over the dimensions (`pca`, like PCA-reduced
patch vectors). Every OpenCL device found is timed.

`--btf SAMPLE.btf` times the searches of a real Texture Optimization
instead: the sample's eigen-textures (k, h, w) synthesized, without
constraints, to an output of twice their side (the paper's schedule and the
refinements); every E-step's queries and candidates are recorded, then each
search runs on all of them, one row per pass. Gaussian vectors favour the
k-d tree (queries as close to the candidates as the candidates are to one
another); Texture Optimization's queries are far from every sample patch
until its last passes, and the tree slows down with that distance.
Usage: python benchmarks/nearest.py [--btf SAMPLE.btf]
"""

import argparse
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


def _searches():
    return [("numpy (BLAS)", nearest_numpy), ("k-d tree", nearest_kdtree)] + [
        (f"opencl {d.name.strip()}", OpenCLNearest(d)) for d in _devices()
    ]


def recorded_e_steps(btf_path):
    """[(pass label, queries (n, d), candidates (M, d))]: every E-step of Texture Optimization synthesizing
    the eigen-textures of `btf_path` to twice their side without constraints."""
    from synthesis.btf import CompressedBTF
    from synthesis.texture_optimization import TOParams, texture_optimization

    sv = np.asarray(CompressedBTF(btf_path).SV[:], np.float32)
    k, h, w = sv.shape
    sample = np.concatenate([sv.transpose(1, 2, 0), np.zeros((h, w, 1), np.float32)], axis=2)
    steps = []

    def record(queries, candidates):
        steps.append((queries.copy(), candidates))
        return nearest_numpy(queries, candidates)

    H, W = 2 * h, 2 * w
    target, valid = np.zeros((H, W, 1), np.float32), np.zeros((H, W, 1), bool)
    texture_optimization(sample, target, valid, (w // 2, h // 2), k, TOParams(), nearest=record, progress=False)
    return steps


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--btf", default=None, help="a compressed sample whose Texture Optimization's searches to time")
    args = ap.parse_args()
    if args.btf:
        return main_recorded(args.btf)
    rng = np.random.default_rng(0)
    searches = _searches()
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


def main_recorded(btf_path):
    steps = recorded_e_steps(btf_path)
    searches = _searches()
    rows, totals = [], {name: 0.0 for name, _ in searches}
    i = 0
    while i < len(steps):
        j = i
        while j < len(steps) and steps[j][1] is steps[i][1]:
            j += 1  # the E-steps of one pass share its candidates
        q0, c = steps[i]
        ref, seconds = None, {}
        for name, search in searches:
            search(q0[:64], c)
            start = time.perf_counter()
            found = [search(q, c)[0] for q, _ in steps[i:j]]
            seconds[name] = time.perf_counter() - start
            totals[name] += seconds[name]
            ref = found if ref is None else ref
            same = np.mean(np.concatenate([a == b for a, b in zip(found, ref)]))
            rows.append(
                [f"pass {len(rows) // len(searches) + 1}: {j - i} x {len(q0)} x {len(c)} x {c.shape[1]}", name]
                + [f"{seconds[name]:.2f}", f"{same:.5f}"]
            )
        i = j
    for name, _ in searches:
        rows.append(["all passes", name, f"{totals[name]:.2f}", ""])
    print(f"nearest on the E-steps of {btf_path}, {date.today()}, {machine()}")
    print(table(["E-steps x queries x candidates x dims", "backend", "seconds", "same index as numpy"], rows))


if __name__ == "__main__":
    main()
