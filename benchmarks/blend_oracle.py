"""Benchmark: how much can any linear use of the photographs' residuals still gain after Texture Optimization?

Issue 14 asks `full` (Texture Optimization, then rounds of Statistical Synthesis and the constrained blend)
to be at most 0.95 times `to` (Texture Optimization alone). The blend is a per-texel linear update of
`to`'s eigen-textures x0 with the photographs' residuals r = b - g(x0): x = x0 + K r. This script fits
such updates on the simulated truth itself (an oracle no method has): z_true = U^T log(truth + eps), the
truth in the sample's basis, and K (with an offset) by least squares of z_true - x0 on features of r,
cross-fitted (fitted on the upper half of the output's synthesized texels, scored on the lower half,
and back), so that no texel is scored with weights fitted on it. Features: r at the texel; r in its
3x3 and 5x5 neighbourhoods; r 5x5 with x0's 8 leading components 3x3 (local context). Beyond linear
updates, "knn" oracles take the mean of z_true - x0 over the KNN_NEIGHBOURS texels of the other half
nearest in the standardized features (a nonparametric regression: any smooth function of the features,
not only a linear one, within what that many neighbours resolve). Rows: ABRDF
RMSE (Eq. 11) of `to`, `full` and each oracle, each as a ratio to `to`, and the blur measure; "basis
floor" is z_true itself outside the sample (the sample's basis, no synthesis error).

If even the oracles stay above 0.95 x `to`, no per-texel (or 5x5) stage 3 fed with these photographs,
linear or not, can meet the must-show: the gain has to come from the synthesis (stage 1) itself.
Usage: python benchmarks/blend_oracle.py [--config 128:256] [--families wood,...] [--sampling dome1-13]
       [--kinds top,random10] [--out DIR]
"""

import argparse
import shutil
import sys
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from enlarge import FAMILIES, prepare_material  # noqa: E402

from _measure import machine, run_btfdome, scratch_folder, table  # noqa: E402
from synthesis.baselines import write_eigen_textures  # noqa: E402
from synthesis.btf import CompressedBTF  # noqa: E402
from synthesis.compress import log_matrix  # noqa: E402
from synthesis.constraint_model import ConstraintModel  # noqa: E402
from synthesis.constraints import read_constraint_set  # noqa: E402
from synthesis.evaluate import abrdf_rmse, blur_measure  # noqa: E402

#: Texel rows of the truth read at once when projecting it onto the sample's basis.
STRIP_ROWS = 32
#: Neighbours averaged by the nonparametric ("knn") oracles.
KNN_NEIGHBOURS = 16
#: Texels of one half whose nearest neighbours in the other half are searched at once.
KNN_CHUNK = 1024


def truth_in_basis(truth, sample):
    """z_true (H, W, k) float64: the truth's log radiance projected onto the sample's U, strip by strip."""
    U = np.asarray(sample.U[:], np.float64)
    Uf = U.reshape(-1, U.shape[-1])
    H, W = truth.height, truth.width
    z = np.empty((H, W, Uf.shape[1]))
    for y in range(0, H, STRIP_ROWS):
        strip = np.asarray(truth.radiance[:, :, y : y + STRIP_ROWS])
        z[y : y + strip.shape[2]] = (Uf.T @ log_matrix(strip, sample.eps).astype(np.float64)).T.reshape(
            strip.shape[2], W, -1
        )
    return z


def neighbourhood(a, radius):
    """(H, W, c) -> (H, W, c (2 radius + 1)^2): every texel's neighbours' values, reflect-padded."""
    H, W = a.shape[:2]
    p = np.pad(a, ((radius, radius), (radius, radius), (0, 0)), mode="reflect")
    side = 2 * radius + 1
    return np.concatenate([p[dy : dy + H, dx : dx + W] for dy in range(side) for dx in range(side)], axis=2)


def cross_fitted_update(x0, z_true, features, synthesized):
    """x0 + [features, 1] K on the synthesized texels, K least squares of z_true - x0 fitted on the other
    half of the rows (upper <-> lower); elsewhere x0. Shapes (H, W, k), (H, W, k), (H, W, f), (H, W)."""
    H, W = synthesized.shape
    F = np.concatenate([features, np.ones((H, W, 1))], axis=2)
    out = x0.copy()
    for fit, apply in _halves(synthesized):
        K, *_ = np.linalg.lstsq(F[fit], (z_true - x0)[fit], rcond=None)
        out[apply] = x0[apply] + F[apply] @ K
    return out


def _halves(synthesized):
    """The synthesized texels (H, W) bool split into upper and lower halves: ((fit, apply), (fit, apply))."""
    upper = np.zeros(synthesized.shape, bool)
    upper[: synthesized.shape[0] // 2] = True
    return ((upper & synthesized, ~upper & synthesized), (~upper & synthesized, upper & synthesized))


def knn_update(x0, z_true, features, synthesized, neighbours=KNN_NEIGHBOURS):
    """x0 + the mean of z_true - x0 over the `neighbours` texels of the other half nearest in `features`
    (each standardized on the fitting half) on the synthesized texels; elsewhere x0. Shapes as in
    `cross_fitted_update`."""
    out = x0.copy()
    for fit, apply in _halves(synthesized):
        F = features[fit]
        mean, std = F.mean(axis=0), F.std(axis=0)
        std = np.where(std > 0, std, 1.0)
        F = ((F - mean) / std).astype(np.float32)
        A = ((features[apply] - mean) / std).astype(np.float32)
        target = (z_true - x0)[fit]
        f2 = (F * F).sum(axis=1)
        step = np.empty((len(A), x0.shape[2]))
        for i in range(0, len(A), KNN_CHUNK):
            a = A[i : i + KNN_CHUNK]
            d2 = f2[None, :] - 2.0 * (a @ F.T)  # |a|^2 is the same for every candidate of a row
            nearest = np.argpartition(d2, neighbours, axis=1)[:, :neighbours]
            step[i : i + len(a)] = target[nearest].mean(axis=1)
        out[apply] = x0[apply] + step
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default="128:256", help="SAMPLE:OUTPUT sizes")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--sampling", default="dome1-13")
    ap.add_argument("--kinds", default="top,random10", help="direction constraint sets (the blend's linear case)")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args()
    n, N = (int(v) for v in args.config.split(":"))
    at = (N - n) // 2
    synthesized = np.ones((N, N), bool)
    synthesized[at : at + n, at : at + n] = False
    scratch = scratch_folder(args.out)
    rows = []
    for family in args.families.split(","):
        d = scratch / f"{family}-{N}"
        truth, sample, _ = prepare_material(d, family, (n, N), args.sampling)
        z_true = truth_in_basis(truth, sample)
        for kind in args.kinds.split(","):
            run_btfdome("constraints", d / "truth.zarr", "--kind", kind, "--seed", 1, "--out", d / kind, "--overwrite")
            results = {}
            for stage in ("to", "full"):
                run_btfdome(
                    "enlarge", d / "sample.btf", d / kind, "--size", f"{N}x{N}", "--sample-at", f"{at},{at}",
                    "--stages", stage, "--out", d / f"{stage}.btf", "--overwrite",
                )  # fmt: skip
                results[stage] = np.asarray(CompressedBTF(d / f"{stage}.btf").SV[:], np.float64).transpose(1, 2, 0)
            x0 = results["to"]
            cset = read_constraint_set(d / kind)
            model = ConstraintModel(sample.U, sample.view_dirs, sample.light_dirs, sample.eps, cset)
            b, valid = model.targets(cset)
            r = np.where(valid, b - model.evaluate(x0.reshape(-1, x0.shape[2])).reshape(b.shape), 0.0)
            r3, context = neighbourhood(r, 1), neighbourhood(x0[..., :8], 1)
            candidates = {
                "to": x0,
                "full": results["full"],
                "oracle r": cross_fitted_update(x0, z_true, r, synthesized),
                "oracle r 3x3": cross_fitted_update(x0, z_true, r3, synthesized),
                "oracle r 5x5": cross_fitted_update(x0, z_true, neighbourhood(r, 2), synthesized),
                "oracle r 5x5, x0 3x3": cross_fitted_update(
                    x0, z_true, np.concatenate([neighbourhood(r, 2), context], 2), synthesized
                ),
                "knn r 3x3": knn_update(x0, z_true, r3, synthesized),
                "knn r 3x3, x0 3x3": knn_update(x0, z_true, np.concatenate([r3, context], 2), synthesized),
                "basis floor": np.where(synthesized[..., None], z_true, x0),
            }
            cells, base = [], None
            for z in candidates.values():
                btf = write_eigen_textures(d / "candidate.btf", sample, z.astype(np.float32), overwrite=True)
                e = abrdf_rmse(btf, truth, progress=False)["abrdf_rmse"]
                base = base or e
                cells.append(f"{e:.4f} ({e / base:.3f}) / {blur_measure(btf, truth):.3f}")
            rows.append([family, f"{n} in {N}", args.sampling, kind, *cells])
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
        shutil.rmtree(d, ignore_errors=True)
    print(
        f"blend oracle, {date.today()}, {machine()}; cells: ABRDF RMSE (ratio to `to`) / blur measure; "
        "oracles: x0 + K features, K fitted on the truth (cross-fitted halves)"
    )
    print(table(["family", "config", "sampling", "constraints", *candidates], rows))


if __name__ == "__main__":
    main()
