"""Benchmark and figures for issue 18: peer reader (btf-extractor) on our default UBO2014 export, Mitsuba 3
against our renderer on a plane, and Mitsuba's speed on the sphere scene.

Writes docs/images/interop-peer.png (ours | btf-extractor | 10 x |difference|, one row per pair) unless
--no-figure. Needs `make peers` for the peer part (skipped with a line otherwise) and mitsuba.
Usage: python benchmarks/interop.py [--out DIR] [--sphere-size 128] [--spp 1]
"""

import argparse
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, scratch_folder, table  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PEER_PYTHON = REPO / ".venv-peers" / "btf-extractor" / "bin" / "python"
PEER_SCRIPT = REPO / "tests" / "synthesis" / "peer_btf_extractor.py"
PAIRS = [(0, 0), (3, 7), (12, 12), (6, 1), (9, 4)]


def relative_rms(image, reference):
    image, reference = np.asarray(image, np.float64), np.asarray(reference, np.float64)
    return float(np.sqrt(((image - reference) ** 2).sum() / (reference**2).sum()))


def main():
    from acquisition.measurement import Measurement
    from btfcore.directions import sampling
    from btfcore.images import write_png
    from simulators.materials import render_measurement
    from synthesis.btf import CompressedBTF
    from synthesis.compress import compress
    from synthesis.render import auto_exposure, render_flat, tonemap
    from synthesis.ubo2014 import export_ubo2014

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--sphere-size", type=int, default=128, help="sphere scene image side in pixels (128)")
    ap.add_argument("--spp", type=int, default=1, help="samples per pixel of the sphere scene (1)")
    ap.add_argument("--no-figure", action="store_true")
    args = ap.parse_args()
    scratch = scratch_folder(args.out)
    d = sampling("dome1-13").directions
    render_measurement("wood", (48, 64), d, d, scratch / "wood.zarr", seed=3, progress=False)
    compress(Measurement(scratch / "wood.zarr"), scratch / "wood.btf", components=12, progress=False)
    btf = CompressedBTF(scratch / "wood.btf")
    print(f"# issue 18 interop, {date.today()}, {machine()}\n")

    stats = export_ubo2014(btf, scratch / "wood-ubo.btf", progress=False)
    print(
        f"default export: colour model {stats['color_model']}, k = {stats['components']}, {stats['dtype']}, "
        f"{stats['bytes']} bytes; stored re-fit error {100 * stats['refit_rms']:.3f}% relative RMS, worst image "
        f"{100 * stats['refit_worst_image_rms']:.3f}%\n"
    )
    if PEER_PYTHON.exists():
        out = scratch / "peer.npz"
        pairs = [f"{v},{l}" for v, l in PAIRS]
        subprocess.run(
            [str(PEER_PYTHON), str(PEER_SCRIPT), str(scratch / "wood-ubo.btf"), str(out), *pairs], check=True
        )
        theirs = np.load(out)["images"]
        rows, strips = [], []
        for image, (v, l) in zip(theirs, PAIRS):
            ours = render_flat(btf, btf.view_dirs[v], btf.light_dirs[l])
            rows.append((v, l, f"{100 * relative_rms(image, ours):.3f}%"))
            exposure = auto_exposure(ours)
            diff = np.abs(image - ours) * 10
            strips.append(np.concatenate([tonemap(x, exposure) for x in (ours, image, diff)], axis=1))
        print("btf-extractor 1.7.0 on the default export vs our render (relative RMS):\n")
        print(table(["view", "light", "relative RMS"], rows) + "\n")
        if not args.no_figure:
            write_png(REPO / "docs" / "images" / "interop-peer.png", np.concatenate(strips, axis=0), overwrite=True)
    else:
        print("btf-extractor is not installed (make peers); peer part skipped\n")

    from synthesis.mitsuba_bsdf import render_mitsuba

    rows = []
    for v, l in PAIRS:
        t = time.perf_counter()
        image = render_mitsuba(
            btf.path, "plane", btf.view_dirs[v], btf.light_dirs[l], width=btf.width, height=btf.height
        )
        seconds = time.perf_counter() - t
        ours = render_flat(btf, btf.view_dirs[v], btf.light_dirs[l])
        rows.append((v, l, f"{relative_rms(image, ours):.2e}", f"{seconds:.2f}"))
    version = __import__("mitsuba").__version__
    print(f"Mitsuba {version} scalar_rgb, plane {btf.width}x{btf.height}, 1 spp, vs our render:\n")
    print(table(["view", "light", "relative RMS", "seconds"], rows) + "\n")
    n = args.sphere_size
    t = time.perf_counter()
    image = render_mitsuba(btf.path, "sphere", d[3], d[8], width=n, height=n, spp=args.spp, tiles_per_uv=2)
    seconds = time.perf_counter() - t
    hit = float((image.sum(axis=-1) > 0).mean())
    mp = n * n / 1e6
    print(
        f"sphere {n}x{n}, {args.spp} spp: {seconds:.1f} s, {seconds / mp:.0f} s per megapixel "
        f"({seconds / (mp * args.spp):.0f} s per million samples; {100 * hit:.0f}% of pixels lit)"
    )


if __name__ == "__main__":
    main()
