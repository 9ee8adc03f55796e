"""How far a photo 10 / 15 degrees off its nominal angles is from the nominal image, texel by texel.

    .venv/bin/python benchmarks/direction_limit.py --size 64 --trials 3

What any correction that knows only the photo and the sample's mean behaviour can reach (issue 5's
radiometric target, 3% relative RMS at camera 10 / light 15 degrees off). For each family and each of
benchmarks/rectify_photos.py's five nominal (view, light) pairs, the camera (and the light, or the flash
with the camera) is moved off nominal by the given angles towards random azimuths (distant, one
direction for every texel), and the image at the actual directions, scaled per colour channel by the
ratio of the centre half's means at nominal and actual (the first-order correction with a perfect
sample mean), is compared with the nominal image: relative RMS over the texels, mean over the trials.
Columns: `analytic` renders the material's own model at the exact directions (no sampling);
`no parallax` the same with the height field's parallax turned off (every texel seen at its own
place); `dome1-25` interpolates the truth sampled at dome1-25 linearly in radiance, as
simulators.outside photographs it. Noise-free.
"""

import argparse

import numpy as np

from btfcore.directions import sampling
from simulators.materials import FAMILIES, MaterialRenderer, surface_maps
from simulators.outside import offset_direction

#: (view, light) indices into dome1-25, as benchmarks/rectify_photos.py.
PAIRS = [(0, 0), (3, 9), (5, 0), (2, 20), (13, 13)]
NAMES = ["top/top flash", "30/30 opposite", "30 view/top light", "30 view/60 light", "60/60 flash"]
SEED = 5


class _Images:
    """Radiance images (H, W, 3) of one material at any directions, three ways (see the module text)."""

    def __init__(self, family, size):
        self.renderer = MaterialRenderer(surface_maps(family, (size, size), SEED), noise=0.0)
        self.dirs = sampling("dome1-25")
        self._cache = {}
        rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
        self._flat = (cols, rows)

    def analytic(self, v, l):
        return self.renderer.image(v, l).astype(np.float64)

    def no_parallax(self, v, l):
        return self.renderer.image(v, l, view_map=self._flat).astype(np.float64)

    def sampled(self, v, l):
        vi, vw = self.dirs.interpolation_weights(v[None])
        li, lw = self.dirs.interpolation_weights(l[None])
        out = 0.0
        for a in range(3):
            for b in range(3):
                if vw[0, a] * lw[0, b] > 0:
                    key = (int(vi[0, a]), int(li[0, b]))
                    if key not in self._cache:
                        self._cache[key] = self.analytic(self.dirs.directions[key[0]], self.dirs.directions[key[1]])
                    out = out + vw[0, a] * lw[0, b] * self._cache[key]
        return out


def _corrected_error(image, v, l, va, la):
    """Relative RMS of the actual image, scaled by the centre half's channel means, against the nominal."""
    nominal, actual = image(v, l), image(va, la)
    s = nominal.shape[0]
    centre = (slice(s // 4, 3 * s // 4),) * 2
    corrected = actual * nominal[centre].mean(axis=(0, 1)) / actual[centre].mean(axis=(0, 1))
    return float(np.sqrt(np.mean((corrected - nominal) ** 2)) / nominal.mean())


def run(families, size, trials, view_off, light_off):
    print(
        f"{size}x{size} texels, camera {view_off:g} deg and light {light_off:g} deg off nominal, "
        f"{trials} random azimuths each; relative RMS after the first-order correction"
    )
    print("| family | pair | analytic | no parallax | dome1-25 |")
    print("|---|---|---|---|---|")
    for family in families:
        images = _Images(family, size)
        rng = np.random.default_rng(7)
        dirs = images.dirs.directions
        for name, (vi, li) in zip(NAMES, PAIRS):
            v, l = dirs[vi], dirs[li]
            errors = []
            for _ in range(trials):
                va = offset_direction(v, view_off, rng)
                la = va if vi == li else offset_direction(l, light_off, rng)
                errors.append(
                    [_corrected_error(f, v, l, va, la) for f in (images.analytic, images.no_parallax, images.sampled)]
                )
            e = np.mean(errors, axis=0)
            print(f"| {family} | {name} | {e[0]:.4f} | {e[1]:.4f} | {e[2]:.4f} |", flush=True)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--view-offset-deg", type=float, default=10.0)
    p.add_argument("--light-offset-deg", type=float, default=15.0)
    a = p.parse_args()
    run(a.families.split(","), a.size, a.trials, a.view_offset_deg, a.light_offset_deg)
