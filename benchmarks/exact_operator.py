"""Enlargement from simulated outside photos with no, first-order and exact direction handling (docs/reprojection.md).

    .venv/bin/python benchmarks/exact_operator.py --size 64 --out /tmp/exact-bench

Renders a leather truth (dome1-25) of SIZE x SIZE texels, compresses its centre half (k = 32) as the
sample, calibrates the outside camera from 8 simulated board photos, photographs the large sample at
the pairs of benchmarks/rectify_photos.py (3 degrees off nominal), then for each of
`btfdome rectify --correction none | first-order | exact` runs `btfdome enlarge` (full, seed 0) and
compares the result with the truth outside the sample's region: the average ABRDF RMSE (Eq. 11, all
directions) and the relative RMSE of the result's images at the constraints' nominal directions.
"ideal" enlarges from the truth's own images at the nominal directions (what a perfect photo gives).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from btfcore.directions import to_theta_phi
from pipeline.cli import main
from simulators.outside import photograph_board, photograph_large_sample
from synthesis.btf import CompressedBTF
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import Constraint, ConstraintSet, read_constraint_set, write_constraint_set
from synthesis.evaluate import abrdf_rmse

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import leather_scene  # noqa: E402

#: (view, light) indices into dome1-25, as benchmarks/rectify_photos.py.
PAIRS = [(0, 0), (3, 9), (5, 0), (2, 20), (13, 13)]
MODES = ("none", "first-order", "exact")


def _direction_text(d):
    t, p = to_theta_phi(np.asarray(d))
    return f"{float(t):.6f},{float(p):.6f}"


def _outside_mean(result, truth, sample_region):
    """Average ABRDF RMSE over the texels outside the sample (the sample's own are pinned in every run)."""
    whole = abrdf_rmse(result, truth, progress=False)
    inside = abrdf_rmse(result, truth, region=sample_region, progress=False)
    n_out = whole["texels"] - inside["texels"]
    return (whole["abrdf_rmse"] * whole["texels"] - inside["abrdf_rmse"] * inside["texels"]) / n_out


def _constraint_errors(result, truth, outside, pairs):
    """Relative RMSE of the result's image at each nominal pair against the truth's, outside the sample."""
    errors = []
    for v, l in pairs:
        rec = result.image(v, l).astype(np.float64)
        ref = truth.image(v, l).astype(np.float64)
        errors.append(float(np.sqrt(np.mean((rec[outside] - ref[outside]) ** 2)) / ref[outside].mean()))
    return errors


def _exact_residual(result, cset, outside):
    """Largest relative per-texel residual of the exact operator on the result (valid texels outside the sample)."""
    model = ConstraintModel(result.U, result.view_dirs, result.light_dirs, result.eps, cset, "exact")
    targets, valid = model.targets(cset)
    z = np.asarray(result.SV[:], np.float64).reshape(model.k, -1).T
    b = targets.reshape(-1, model.m).astype(np.float64)
    r = np.where(valid.reshape(-1, model.m), model.evaluate(z, np.arange(len(z))) - b, 0.0)
    return float((np.abs(r).max(axis=1) / np.abs(b).max(axis=1))[outside.ravel()].max())


def run(size, camera_size, out, offset_deg, pairs, blend_noise):
    out.mkdir(parents=True, exist_ok=True)
    truth, region, holder = leather_scene(out, size)
    dirs, at = truth.view_dirs, region.x
    boards = photograph_board(out / "boards", holder, camera_size=camera_size, count=8, seed=3, progress=False)
    board_args = [
        "--squares",
        f"{holder.squares[0]}x{holder.squares[1]}",
        "--square-mm",
        str(holder.square_mm),
        "--marker-mm",
        str(holder.marker_mm),
    ]
    assert (
        main(["calibrate", "camera", str(boards[0].parent), *board_args, "--out", str(out / "calibration.json")]) == 0
    )
    shots = photograph_large_sample(
        out / "truth.zarr",
        out / "shots",
        pairs,
        camera_size=camera_size,
        seed=7,
        holder=holder,
        offset_deg=offset_deg,
        progress=False,
    )
    nominal = [f"{_direction_text(s['nominal_view'])}/{_direction_text(s['nominal_light'])}" for s in shots]
    lights = ["flash" if s["flash"] else ",".join(f"{v:.9f}" for v in s["light_pos_m"]) for s in shots]
    ideal = ConstraintSet(
        (size, size),
        [Constraint("direction", dirs[v], truth.image(v, l), dirs[l]) for v, l in pairs],
        {"stage": "benchmark ideal"},
    )

    write_constraint_set(out / "C-ideal", ideal, overwrite=True)
    outside = np.ones((size, size), bool)
    outside[at : at + size // 2, at : at + size // 2] = False
    rows = {}
    for mode in ("ideal",) + MODES:
        folder = out / f"C-{mode}"
        if mode != "ideal":
            assert (
                main(
                    [
                        "rectify",
                        *[str(s["path"]) for s in shots],
                        "--calibration",
                        str(out / "calibration.json"),
                        "--sample",
                        str(out / "sample.btf"),
                        "--nominal",
                        *nominal,
                        *[f"--light-position={v}" for v in lights],
                        "--texels",
                        f"{size}x{size}",
                        "--sample-at",
                        f"{at},{at}",
                        *board_args,
                        "--correction",
                        mode,
                        "--out",
                        str(folder),
                        "--overwrite",
                    ]
                )
                == 0
            )
        start = time.perf_counter()
        assert (
            main(
                [
                    "enlarge",
                    str(out / "sample.btf"),
                    str(folder),
                    "--size",
                    f"{size}x{size}",
                    "--sample-at",
                    f"{at},{at}",
                    "--stages",
                    "full",
                    "--blend-noise",
                    str(blend_noise),
                    "--out",
                    str(out / f"{mode}.btf"),
                    "--overwrite",
                ]
            )
            == 0
        )
        seconds = time.perf_counter() - start
        result = CompressedBTF(out / f"{mode}.btf")
        residual = _exact_residual(result, read_constraint_set(folder), outside) if mode == "exact" else None
        rows[mode] = (
            _outside_mean(result, truth, region),
            _constraint_errors(result, truth, outside, pairs),
            seconds,
            residual,
        )
    print(
        f"{size}x{size} from {size // 2}x{size // 2}, {len(pairs)} photos of {camera_size[0]}x{camera_size[1]}, "
        f"offset {offset_deg} degrees, blend noise {blend_noise}; outside the sample:"
    )
    for mode, (rmse, errors, seconds, residual) in rows.items():
        extra = "" if residual is None else f", exact-operator residual {residual:.1e}"
        print(
            f"  {mode:12s} ABRDF RMSE {rmse:.5f}; at the constraints' directions "
            f"{' '.join(f'{e:.4f}' for e in errors)} (mean {np.mean(errors):.4f}); enlarge {seconds:.1f} s{extra}"
        )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--camera", default="640x480")
    p.add_argument("--offset-deg", type=float, default=3.0)
    p.add_argument("--pairs", type=int, default=len(PAIRS), help="use the first N pairs")
    p.add_argument("--blend-noise", type=float, default=0.0, help="btfdome enlarge --blend-noise (default 0)")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    run(a.size, tuple(int(v) for v in a.camera.split("x")), a.out, a.offset_deg, PAIRS[: a.pairs], a.blend_noise)
