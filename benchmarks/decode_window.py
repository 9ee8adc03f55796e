"""Benchmark: decoding a window of a raw photo against the whole, and the camera projection in numpy against
cv2.projectPoints (issue 16: assembly and rectification).

Decoding: a simulated DNG of each size (uniform noise over a smooth scene) decoded whole and at a centred
window of the given share of its pixels (the demo's dome photos: the texels read 13 to 14% of a 1600x1200
photo), CPU seconds per decode (median of REPEATS) and whether the window's pixels equal the whole's.
Projection: `PinholeCamera.project` against `project_reference` (cv2.projectPoints) for a rectification's
points (the demo's outside photos: 256 x 256 texels x 4 x 4 sub-samples), CPU seconds and the largest
difference in pixels.
With `--run DIR` (a finished demo's run folder, e.g. DEMO/run): also the assembly's CPU seconds per
bracket pair (`reprojection.assemble.rectified_shot`: decode, merge, rectify) over SHOTS of its shots.
Usage: python benchmarks/decode_window.py [--sizes 1600x1200,2880x2160] [--share 0.14] [--run DEMO/run]
"""

import argparse
import statistics
import sys
import tempfile
import time
from datetime import date
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, table  # noqa: E402
from acquisition.dng import write_dng  # noqa: E402
from acquisition.raw import decode_linear  # noqa: E402
from reprojection.geometry import PinholeCamera  # noqa: E402

REPEATS = 5
#: Bracket pairs of a demo run timed with --run: every view at every fourth light.
SHOTS_LIGHT_STEP = 4
PROJECTED_POINTS = (256 * 4) ** 2


def _cpu(fn):
    """Median CPU seconds of REPEATS calls of fn(), and its last result."""
    times = []
    for _ in range(REPEATS):
        start = time.process_time()
        result = fn()
        times.append(time.process_time() - start)
    return statistics.median(times), result


def decode_rows(sizes, share, folder):
    rng = np.random.default_rng(0)
    rows = []
    for w, h in sizes:
        y, x = np.mgrid[0:h, 0:w]
        scene = 5000 + 3000 * np.sin(x / 41.0) * np.cos(y / 29.0) + rng.uniform(-2000, 2000, (h, w))
        path = Path(folder) / f"photo-{w}x{h}.dng"
        write_dng(path, scene.clip(0, 16383).astype(np.uint16), black_level=512, white_level=16383, exposure_s=0.02)
        side = np.sqrt(share)
        ww, wh = int(w * side), int(h * side)
        window = ((w - ww) // 2, (h - wh) // 2, (w + ww) // 2, (h + wh) // 2)
        whole_s, whole = _cpu(partial(decode_linear, path))
        part_s, part = _cpu(partial(decode_linear, path, window=window))
        x0, y0, x1, y1 = window
        equal = np.array_equal(part.rgb, whole.rgb[y0:y1, x0:x1])
        rows.append([f"{w}x{h}", f"{window}", f"{whole_s:.3f}", f"{part_s:.3f}", f"{whole_s / part_s:.1f}", equal])
    return rows


def projection_row():
    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    K = np.array([[6000.0, 0, 1440], [0, 6000.0, 1080], [0, 0, 1]])
    camera = PinholeCamera((2880, 2160), K, [-0.08, 0.03, 1e-4, -2e-4, 0.01], R, [0.0, 0.0, 0.6])
    points = np.c_[rng.uniform(-0.03, 0.03, (PROJECTED_POINTS, 2)), np.zeros(PROJECTED_POINTS)]
    numpy_s, uv = _cpu(lambda: camera.project(points))
    opencv_s, reference = _cpu(lambda: camera.project_reference(points))
    diff = float(np.abs(uv - reference).max())
    return [f"{PROJECTED_POINTS}", f"{numpy_s:.3f}", f"{opencv_s:.3f}", f"{opencv_s / numpy_s:.1f}", f"{diff:.1e}"]


def assembly_row(run):
    """CPU seconds per bracket pair of `rectified_shot` over a demo run's shots."""
    import json

    from acquisition.session import CaptureSession
    from calibration.calibfile import load_calibration
    from reprojection import assemble

    config = json.loads((Path(run) / "run.json").read_text())["config"]
    sample, holder = config["sample"], config["holder"]
    layout = assemble.SampleLayout.on_board(
        sample["texels"][::-1], sample["pitch_mm"], holder["squares"][::-1], holder["square_mm"]
    )
    session = CaptureSession.resume(Path(run) / "session", lock=False)
    calibration = load_calibration(Path(run) / "dome-calibration.json")
    poses = assemble.dome_cameras_from_calibration(calibration, set(session.plan.cameras))
    cameras = {c: assemble._camera(calibration, poses[c], layout) for c in set(session.plan.cameras)}
    items = [
        (*assemble._shot_files(session, v, li), cameras[session.plan.cameras[v]], layout.grid)
        for v in range(len(session.plan.cameras))
        for li in range(0, len(session.plan.lights), SHOTS_LIGHT_STEP)
    ]
    start = time.process_time()
    for item in items:
        assemble.rectified_shot(*item)
    return [str(run), f"{len(items)}", f"{(time.process_time() - start) / len(items):.3f}"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1600x1200,2880x2160")
    ap.add_argument("--share", type=float, default=0.14, help="the window's share of the photo's pixels")
    ap.add_argument("--run", default=None, help="a finished demo's run folder: time its assembly per shot")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    print(f"# decode_window ({date.today()}, {machine()}), CPU s, median of {REPEATS}")
    with tempfile.TemporaryDirectory() as folder:
        rows = decode_rows(sizes, args.share, folder)
    print(table(["photo", "window (x0, y0, x1, y1)", "whole s", "window s", "x faster", "window equal"], rows))
    print()
    print(table(["points", "numpy s", "cv2.projectPoints s", "x faster", "max difference px"], [projection_row()]))
    if args.run:
        print()
        print(table(["demo run", "bracket pairs", "CPU s per pair"], [assembly_row(args.run)]))


if __name__ == "__main__":
    main()
