"""Benchmark: our complex steerable pyramid (`synthesis.steerable`) against pyrtools' SteerablePyramidFreq.

Both are frequency-domain pyramids with the same raised-cosine masks
(issue 19 point 7 asks whether the library should replace ours). On
seeded Gaussian noise and on one eigen-texture-like image (smoothed noise),
4 scales and 4 orientations (pyrtools: height 4, order 3, complex): seconds
of build and of reconstruction (best of REPEATS), the largest reconstruction
error relative to the image's largest value, and the agreement of the
bands (relative RMS difference of each complex band, worst over bands, and
of the high-pass residual and the low-pass band). pyrtools' complex band is
ours times i (another phase convention; the magnitudes, which Statistical
Synthesis uses, are the same), so ours are compared times i.
pyrtools is not a dependency of btfdome: `pip install pyrtools` to run this.
Usage: python benchmarks/steerable.py [--sizes 256,512]
"""

import argparse
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, table  # noqa: E402
from synthesis.steerable import build, reconstruct  # noqa: E402

SCALES, ORIENT = 4, 4
REPEATS = 3


def _best(fn):
    best, out = np.inf, None
    for _ in range(REPEATS):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def _rel(a, b):
    return float(np.sqrt(np.mean(np.abs(a - b) ** 2) / np.mean(np.abs(b) ** 2)))


def main():
    import pyrtools as pt

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="256,512")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for n in (int(v) for v in args.sizes.split(",")):
        noise = rng.normal(size=(n, n))
        smooth = np.fft.ifft2(
            np.fft.fft2(noise) * np.exp(-0.5 * (np.fft.fftfreq(n)[:, None] ** 2 + np.fft.fftfreq(n) ** 2) / 0.05**2)
        ).real
        for name, image in (("noise", noise), ("smoothed noise", smooth)):
            build(image, SCALES, ORIENT)  # warm the mask caches as a pass of Statistical Synthesis would
            t_build, ours = _best(lambda image=image: build(image, SCALES, ORIENT))
            t_rec, back = _best(lambda ours=ours: reconstruct(ours))
            t_pt_build, theirs = _best(
                lambda image=image: pt.pyramids.SteerablePyramidFreq(
                    image, height=SCALES, order=ORIENT - 1, is_complex=True
                )
            )
            t_pt_rec, pt_back = _best(lambda theirs=theirs: theirs.recon_pyr())
            scale = np.abs(image).max()
            bands = [
                _rel(1j * ours.bands[s][k], theirs.pyr_coeffs[(s, k)]) for s in range(SCALES) for k in range(ORIENT)
            ]
            rows.append(
                [
                    f"{n}x{n}",
                    name,
                    f"{t_build:.3f} / {t_pt_build:.3f}",
                    f"{t_rec:.3f} / {t_pt_rec:.3f}",
                    f"{np.abs(back - image).max() / scale:.1e} / {np.abs(pt_back - image).max() / scale:.1e}",
                    f"{max(bands):.1e}",
                    f"{_rel(ours.highpass, theirs.pyr_coeffs['residual_highpass']):.1e}",
                    f"{_rel(ours.lowpass, theirs.pyr_coeffs['residual_lowpass']):.1e}",
                ]
            )
            print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    print(f"steerable, {date.today()}, {machine()}; {SCALES} scales, {ORIENT} orientations; cells: ours / pyrtools")
    print(
        table(
            [
                "image",
                "content",
                "build s",
                "reconstruct s",
                "max reconstruction error (relative)",
                "bands: worst relative RMS difference",
                "high-pass",
                "low-pass",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    main()
