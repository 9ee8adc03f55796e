"""Time the simulated camera (render, expose, DNG) and RAW decoding (AHD and half size).

Usage: python benchmarks/camera_speed.py [--width 240 --height 180 --shots 130]
Prints one line per stage with milliseconds per shot (median of the shots).
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _measure import machine  # noqa: E402
from acquisition.dng import write_dng  # noqa: E402
from acquisition.raw import check_raw, decode_linear  # noqa: E402
from btfcore.directions import dome1_geometry, sampling  # noqa: E402
from simulators.camera import SampleHolder, SensorModel, SimulatedCamera, dome_cameras, expose  # noqa: E402


def _median_ms(fn, items):
    times = []
    for item in items:
        start = time.perf_counter()
        fn(item)
        times.append(1000.0 * (time.perf_counter() - start))
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--shots", type=int, default=130)
    args = parser.parse_args()
    views = sampling("dome1-13").directions
    holder, sensor = SampleHolder(), SensorModel()
    rng = np.random.default_rng(0)
    texture = rng.uniform(0.05, 0.8, (48, 48, 3)).astype(np.float32)
    start = time.perf_counter()
    cameras = [
        SimulatedCamera(f"cam{i:03d}", model, sensor, holder)
        for i, model in enumerate(dome_cameras(dome1_geometry(), views, width=args.width, height=args.height))
    ]
    for camera in cameras:
        camera.render(texture, (0.0, 0.0, 1.0))
    setup_ms = 1000.0 * (time.perf_counter() - start) / len(cameras)
    jobs = [(cameras[i % len(cameras)], views[(i * 5) % len(views)]) for i in range(args.shots)]
    with tempfile.TemporaryDirectory() as tmp:
        paths = [Path(tmp) / f"IMG_{i:05d}.dng" for i in range(args.shots)]
        capture = _median_ms(
            lambda i: jobs[i][0].capture(texture, jobs[i][1], 1 / 30, paths[i], rng), range(args.shots)
        )
        render = _median_ms(lambda i: jobs[i][0].render(texture, jobs[i][1]), range(args.shots))
        image = cameras[0].render(texture, views[0])
        exposing = _median_ms(lambda i: expose(image, 1 / 30, sensor, rng), range(args.shots))
        mosaic = expose(image, 1 / 30, sensor, rng)
        spare = [Path(tmp) / f"w{i}.dng" for i in range(args.shots)]
        writing = _median_ms(
            lambda i: write_dng(
                spare[i], mosaic, black_level=sensor.black_level, white_level=sensor.white_level, exposure_s=1 / 30
            ),
            range(args.shots),
        )
        checking = _median_ms(check_raw, paths)
        full = _median_ms(decode_linear, paths)
        half = _median_ms(lambda p: decode_linear(p, half_size=True), paths)
    print(f"machine: {machine()}; {args.width}x{args.height} px, {args.shots} shots, sample 48x48 texels")
    print(f"first shot of each camera (lens lattice once, kernel compiled or loaded once): {setup_ms:.1f} ms")
    for name, ms in [
        ("capture (render + expose + write DNG)", capture),
        ("  render", render),
        ("  expose", exposing),
        ("  write DNG", writing),
        ("check_raw", checking),
        ("decode_linear (AHD)", full),
        ("decode_linear (half size)", half),
    ]:
        print(f"{name}: {ms:.1f} ms per shot")


if __name__ == "__main__":
    main()
