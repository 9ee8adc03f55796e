"""Benchmark: the paper's enlargement experiment on simulated materials.

For each family (the design families wood, leather, carpet and the held-out
stone, fabric, metal, simulators.materials) and configuration (sample
128x128 in the centre of 256x256, the paper's Fig. 3c; 256x256 in 512x512,
Fig. 3b): render the whole sample's measurement (`--sampling`: dome1-13,
dome1-25 with views to 60 degrees, or the full dome1 at a small size) as
ground truth, compress its centre
(k = 64) as the measured sample, extract the top, random10 and mean
constraint sets, and compare the methods by average ABRDF RMSE (Eq. 11)
against the truth, with E_ref (the whole truth compressed at k = 64) and
the blur measure (RMS difference of radial log power spectra of renders,
decades), and `full`'s self-estimate `estimated_abrdf_rmse` beside its true
error. `to`, `to+ps` and `full` (`--stages`) run through `btfdome enlarge` in a child
process, for seconds and peak memory (reported for `full`); `tile` and
`guided-nn` are the baselines of benchmarks/baselines.py.
Usage: python benchmarks/enlarge.py [--configs 128:256,256:512] [--families wood,...,metal]
       [--sampling dome1-13|dome1-25|dome1] [--kinds top,random10,mean] [--stages to,full]
       [--out DIR --keep]
"""

import argparse
import json
import shutil
import sys
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import compress_sample, machine, run_btfdome, scratch_folder, table  # noqa: E402
from acquisition.measurement import Measurement  # noqa: E402
from synthesis.baselines import guided_nn, tile, write_eigen_textures  # noqa: E402
from synthesis.btf import CompressedBTF  # noqa: E402
from synthesis.constraints import read_constraint_set  # noqa: E402
from synthesis.evaluate import abrdf_rmse, blur_measure  # noqa: E402

KINDS = ("top", "random10", "mean")
STAGES = ("to", "to+ps", "full")
FAMILIES = ("wood", "leather", "carpet", "stone", "fabric", "metal")


def _score(btf, truth):
    return abrdf_rmse(btf, truth, progress=False)["abrdf_rmse"], blur_measure(btf, truth)


def prepare_material(d, family, config, sampling):
    """Render `family` at the output size into d/truth.zarr, compress all of it (E_ref) and its centre (the
    measured sample, d/sample.btf, k = 64). config = (sample side, output side). Returns (truth
    Measurement, sample CompressedBTF, E_ref). Inputs a --keep run left in d (d/inputs.json says which)
    are reused."""
    n, N = config
    at = (N - n) // 2
    record = d / "inputs.json"
    made = {"family": family, "config": [n, N], "sampling": sampling}
    if record.exists() and {k: v for k, v in json.loads(record.read_text()).items() if k != "e_ref"} == made:
        return Measurement(d / "truth.zarr"), CompressedBTF(d / "sample.btf"), json.loads(record.read_text())["e_ref"]
    record.unlink(missing_ok=True)
    d.mkdir(parents=True, exist_ok=True)
    run_btfdome(
        "material",
        "--family",
        family,
        "--size",
        f"{N}x{N}",
        "--sampling",
        sampling,
        "--out",
        d / "truth.zarr",
        "--overwrite",
    )
    run_btfdome("compress", d / "truth.zarr", "--components", 64, "--out", d / "ref.btf", "--overwrite")
    compress_sample(d, at, n, "--overwrite")
    truth = Measurement(d / "truth.zarr")
    e_ref = abrdf_rmse(CompressedBTF(d / "ref.btf"), truth, progress=False)["abrdf_rmse"]
    record.write_text(json.dumps({**made, "e_ref": e_ref}))
    return truth, CompressedBTF(d / "sample.btf"), e_ref


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--configs", default="128:256,256:512", help="SAMPLE:OUTPUT sizes")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--sampling", default="dome1-13", help="view and light sampling of the measurement")
    ap.add_argument("--kinds", default=",".join(KINDS), help="constraint sets")
    ap.add_argument("--stages", default=",".join(STAGES), help="enlarge stages to run (full always last)")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep each material's inputs in --out, reused by later runs")
    ap.add_argument("--enlarge-args", default="", help="more arguments for btfdome enlarge, e.g. '--final-vote select'")
    args = ap.parse_args()
    extra = args.enlarge_args.split()
    stages = [st for st in STAGES if st in args.stages.split(",")]
    scratch = scratch_folder(args.out)
    rows = []
    for config in args.configs.split(","):
        n, N = (int(v) for v in config.split(":"))
        at = (N - n) // 2
        for family in args.families.split(","):
            d = scratch / f"{family}-{n}-in-{N}-{args.sampling}"
            truth, sample, e_ref = prepare_material(d, family, (n, N), args.sampling)
            z = np.asarray(sample.SV[:]).transpose(1, 2, 0)
            e_tile, b_tile = _score(
                write_eigen_textures(d / "tile.btf", sample, tile(z, (N, N), (at, at)), overwrite=True), truth
            )
            for kind in args.kinds.split(","):
                run_btfdome(
                    "constraints", d / "truth.zarr", "--kind", kind, "--seed", 1, "--out", d / kind, "--overwrite"
                )
                cset = read_constraint_set(d / kind)
                e_gnn, b_gnn = _score(
                    write_eigen_textures(d / "gnn.btf", sample, guided_nn(sample, cset, z), overwrite=True), truth
                )

                def cell(e, b, e_ref=e_ref):
                    return f"{e:.4f} ({e / e_ref:.2f}x) / {b:.3f}"

                cells, timing = [], {}
                for stage in stages:
                    timing[stage] = run_btfdome(
                        "enlarge",
                        d / "sample.btf",
                        d / kind,
                        "--size",
                        f"{N}x{N}",
                        "--sample-at",
                        f"{at},{at}",
                        "--stages",
                        stage,
                        *extra,
                        "--out",
                        d / "result.btf",
                        "--overwrite",
                    )
                    cells.append(cell(*_score(CompressedBTF(d / "result.btf"), truth)))
                seconds, rss, full = timing[stages[-1]]
                true = _score(CompressedBTF(d / "result.btf"), truth)[0]
                est = full["estimated_abrdf_rmse"]
                rows.append(
                    [
                        family,
                        f"{n} in {N}",
                        kind,
                        f"{e_ref:.4f}",
                        cell(e_tile, b_tile),
                        cell(e_gnn, b_gnn),
                        *cells,
                        "-" if est is None else f"{est:.4f} ({est / true - 1:+.0%})",
                        f"{timing[stages[0]][0]:.1f}",
                        f"{seconds:.1f}",
                        f"{rss:.0f}",
                        str(len(full["round_changes"])),
                    ]
                )
                print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
            if not args.keep:
                shutil.rmtree(d, ignore_errors=True)
    print(
        f"enlarge, {date.today()}, {machine()}; sampling {args.sampling}; enlarge arguments: "
        f"{' '.join(extra) or 'defaults'}; cells: ABRDF RMSE (x E_ref) / blur measure; estimated: "
        f"{stages[-1]}'s estimated_abrdf_rmse (its deviation from the true error)"
    )
    print(
        table(
            [
                "family",
                "config",
                "constraints",
                "E_ref",
                "tile",
                "guided-nn",
                *stages,
                "estimated",
                f"{stages[0]} s",
                f"{stages[-1]} s",
                f"{stages[-1]} peak RSS MB",
                "rounds",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    main()
