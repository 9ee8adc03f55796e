"""Protocol round trip per command over a pseudo-terminal, and host-side overhead per shot.

    python benchmarks/capture_overhead.py [--commands 2000] [--shots 200]

Round trip: DomeController against the simulated firmware on a real
pseudo-terminal (the firmware's EXPOSE sleeps the exposure: 1 us here).
Per-shot overhead: the host's work for one shot once the file is in the hot
folder, for a small simulated DNG and for a 24-megapixel one, in two parts: on
the capture loop's critical path (arm, wait for completeness, take the file
into the session) and on the verifier thread, overlapped with the next shots
(verify by decoding, sha256, move into raw/, fsync'd journal line); plus a whole
capture on the simulated dome with recorded shots, as wall time per shot minus
exposure. Targets: under 5 ms per command, under 50 ms per shot.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, table  # noqa: E402
from acquisition.cameras import HotFolderCamera, camera_folder  # noqa: E402
from acquisition.capture import run_plan  # noqa: E402
from acquisition.controller import DomeController  # noqa: E402
from acquisition.dng import write_dng  # noqa: E402
from acquisition.plan import Shot, measurement_plan  # noqa: E402
from acquisition.session import CaptureSession  # noqa: E402
from btfcore.directions import sampling  # noqa: E402
from simulators.dome import RecordedShots, RenderedShots, SimulatedDome  # noqa: E402
from simulators.firmware import Firmware  # noqa: E402
from simulators.link import PtyLink  # noqa: E402
from simulators.materials import render_measurement  # noqa: E402

SENSOR_SIZES = {"160x120 (test camera)": (120, 160), "6000x4000 (24 MP)": (4000, 6000)}


def _ms(samples):
    samples = sorted(samples)
    return f"{1000 * statistics.median(samples):.2f}", f"{1000 * samples[int(0.95 * (len(samples) - 1))]:.2f}"


def round_trips(n):
    firmware = Firmware(13, 13, lambda *a: None, layout="dome1-13")
    rows = []
    with PtyLink(firmware) as link, DomeController(link.port) as c:
        commands = {
            "PING": c.ping,
            "LIGHT 3 ON": lambda: c.light(3, True),
            "STATUS": c.status,
            "EXPOSE 3 1 ALL": lambda: c.expose(3, 1),
        }
        for name, call in commands.items():
            times = []
            for _ in range(n):
                t = time.perf_counter()
                call()
                times.append(time.perf_counter() - t)
            rows.append([name, n, *_ms(times), "yes" if statistics.median(times) < 5e-3 else "no"])
    return rows


def per_shot(folder, n):
    rows = []
    dome_dirs = sampling("dome1-13").directions
    plan = measurement_plan("dome1-13", dome_dirs, dome_dirs)
    rng = np.random.default_rng(0)
    for label, (h, w) in SENSOR_SIZES.items():
        mosaic = rng.integers(600, 9000, (h, w), dtype=np.uint16)
        master = folder / f"master-{w}.dng"
        write_dng(master, mosaic, black_level=512, white_level=16383, exposure_s=0.01)
        session = CaptureSession.create(folder / f"session-{w}", plan, {"dome_id": "bench"})
        (folder / f"drop-{w}").mkdir()
        camera = HotFolderCamera(0, camera_folder(folder / f"drop-{w}", 0))
        critical, background = [], []
        shots = plan.shots()[: min(n, 169)]
        for i, shot in enumerate(shots):
            target = camera.folder / f"IMG_{i:05d}.dng"
            target.write_bytes(master.read_bytes())
            time.sleep(0.03)  # the file was written a moment ago, as by tethering software
            t = time.perf_counter()
            assert camera.arm() == [target]
            staged = session.stage(camera.collect(time.monotonic() + 5), camera.name)
            t1 = time.perf_counter()
            camera.verify(staged)
            session.record(Shot(shot.view, shot.light, 0, shot.exposure_us), camera.name, staged)
            critical.append(t1 - t)
            background.append(time.perf_counter() - t1)
        session.close("complete")
        rows.append(
            [
                label,
                len(critical),
                f"{master.stat().st_size / 1e6:.1f}",
                *_ms(critical),
                *_ms(background),
                "yes" if statistics.median(critical) < 50e-3 else "no",
            ]
        )
    return rows


def whole_capture(folder):
    dirs = sampling("dome1-13").directions
    render_measurement("wood", (32, 32), dirs, dirs, folder / "wood.zarr", seed=1, progress=False)
    recorded = folder / "recorded"
    with SimulatedDome(RenderedShots(folder / "wood.zarr", camera_size=(160, 120)), folder / "drop1") as dome:
        _capture(dome, folder / "drop1", recorded)
    with SimulatedDome(RecordedShots(recorded), folder / "drop2") as dome:
        report, stats = _capture(dome, folder / "drop2", folder / "replayed")
    n = report.shots
    per_shot_ms = 1000 * (report.seconds - report.exposure_s) / n
    return [
        [
            "dome1-13, recorded 160x120 DNGs",
            n,
            report.triggers,
            f"{report.seconds:.2f}",
            f"{report.exposure_s:.2f}",
            f"{per_shot_ms:.1f}",
            stats["commands"],
        ]
    ]


def _capture(dome, drop, session_dir):
    with DomeController(dome.port) as c:
        dirs, _ = c.info.directions()
        plan = measurement_plan("dome1-13", dirs, dirs, exposure_us=2000)
        with CaptureSession.create(session_dir, plan, c.info.as_dict()) as session:
            cams = {i: HotFolderCamera(i, camera_folder(drop, i)) for i in plan.cameras}
            report = run_plan(c, session, cams, file_timeout_s=10, progress=False)
        return report, c.stats


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--commands", type=int, default=2000)
    p.add_argument("--shots", type=int, default=100)
    args = p.parse_args()
    print(f"machine: {machine()}; date {time.strftime('%Y-%m-%d')}\n")
    print(table(["command", "n", "median ms", "p95 ms", "< 5 ms"], round_trips(args.commands)))
    with tempfile.TemporaryDirectory(prefix="btfdome-bench-") as tmp:
        print()
        print(
            table(
                [
                    "file",
                    "shots",
                    "MB",
                    "loop median ms",
                    "loop p95 ms",
                    "verifier median ms",
                    "verifier p95 ms",
                    "loop < 50 ms",
                ],
                per_shot(Path(tmp), args.shots),
            )
        )
        print()
        print(
            table(
                ["capture", "shots", "triggers", "wall s", "exposure s", "ms per shot", "commands"],
                whole_capture(Path(tmp)),
            )
        )


if __name__ == "__main__":
    main()
