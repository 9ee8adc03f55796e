"""colour-science against our former numpy colour code (tests/calibration/_color_reference.py), side by side.

CIEDE2000 on seeded CIELAB pairs, linear Rec.709 -> CIELAB D50, and the 3x3 / 3x4 fits on the real chart's
patch colours (../shared/realdata/raw/colorchart.dng): seconds (best of a few runs) and the largest difference.
Prints a Markdown table; run from the repository root.
"""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test oracle lives under tests/
from _measure import machine  # noqa: E402
from acquisition.raw import decode_linear  # noqa: E402
from calibration import color  # noqa: E402
from tests.calibration import _color_reference as ours  # noqa: E402

REPEATS = 5


def best_seconds(f, *args, repeats=REPEATS):
    """Shortest of `repeats` runs of f(*args) in seconds, and its value."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = f(*args)
        times.append(time.perf_counter() - start)
    return min(times), value


def main():
    rng = np.random.default_rng(0)
    rows = []
    for n in (24, 100_000):
        lab1 = rng.uniform([0, -100, -100], [100, 100, 100], size=(n, 3))
        lab2 = rng.uniform([0, -100, -100], [100, 100, 100], size=(n, 3))
        t_ours, a = best_seconds(ours.delta_e_2000, lab1, lab2)
        t_lib, b = best_seconds(color.delta_e_2000, lab1, lab2)
        rows.append((f"CIEDE2000, {n} pairs", t_ours, t_lib, f"{np.abs(a - b).max():.1e} dE"))
        rgb = rng.uniform(-0.05, 1.2, size=(n, 3))
        t_ours, a = best_seconds(ours.rec709_to_lab_d50, rgb)
        t_lib, b = best_seconds(color.rec709_to_lab_d50, rgb)
        rows.append((f"Rec.709 -> CIELAB D50, {n} colours", t_ours, t_lib, f"{np.abs(a - b).max():.3f} Lab"))
    image = decode_linear(Path(__file__).resolve().parents[2] / "shared" / "realdata" / "raw" / "colorchart.dng")
    patches, _ = color.patch_colors(image.rgb, color.find_colorchecker(image.rgb))
    for model in ("linear", "affine"):
        t_ours, (matrix, _) = best_seconds(
            ours.fit_color_matrix, patches, color.COLORCHECKER24_LAB_D50, model, repeats=1
        )
        t_lib, fit = best_seconds(color.fit_color_matrix, patches, color.COLORCHECKER24_LAB_D50, model, repeats=1)
        former = color.delta_e_2000(
            color.rec709_to_lab_d50(color.apply_color_matrix(matrix, patches)), color.COLORCHECKER24_LAB_D50
        )
        rows.append(
            (f"fit {model}, real chart", t_ours, t_lib, f"mean dE {former.mean():.3f} -> {fit.delta_e_mean:.3f}")
        )
    print(f"Machine: {machine()}\n")
    print("| what | ours s | colour-science s | difference |")
    print("|---|---|---|---|")
    for what, a, b, diff in rows:
        print(f"| {what} | {a:.2e} | {b:.2e} | {diff} |")


if __name__ == "__main__":
    main()
