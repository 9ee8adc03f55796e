"""Peak memory of a whole simulated dome session: render, capture (flat field and sample), assemble, compress.

Usage: python benchmarks/session_memory.py [--sampling dome1 --texels 16 --camera 160x120 --brackets 1]

Each stage is the `btfdome` command a user would run, in child processes: `btfdome simulate` (the dome:
firmware on a pseudo-terminal, cameras rendering DNGs) beside `btfdome capture` for the two captures. The
peak resident memory of the process tree (children included) is sampled by `btfcore.memory.PeakMemory`.
The calibration is written from the simulated cameras' true models (cameras this small show markers too
small to detect; `btfdome calibrate` is not what is measured here). At 160x120 two grazing cameras (67.5
degrees) see only about one pixel per texel across, and their flat field picks up the board beside the
sample, which assembly refuses; 240x180 is the smallest default that assembles. Prints one line per stage (wall
seconds, shots or images, peak MB) and whether every stage stays within --limit-mb (default 2048).
Writes into a temporary folder (--out to keep it); a full dome1 session of 240x180 DNGs takes about 2.2 GB
of disk.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _measure import machine  # noqa: E402
from acquisition.measurement import Measurement  # noqa: E402
from btfcore.directions import dome1_geometry, sampling  # noqa: E402
from btfcore.memory import PeakMemory  # noqa: E402
from calibration.calibfile import update_calibration  # noqa: E402
from simulators.camera import dome_cameras  # noqa: E402
from simulators.dome import holder_for  # noqa: E402

FLAT_RADIANCE = 0.5
#: Exposure of the one bracket: dome1's grazing highlights reach radiance 2.2 in the wood truth, which
#: 20 ms saturates (at about 1.7); 10 ms keeps them (at 3.3) with the rest well exposed.
EXPOSURE_US = 10000
#: Seconds the simulated dome may take to come up (it imports and opens its pseudo-terminal).
DOME_START_S = 120


def _btfdome(*args):
    return [sys.executable, "-m", "pipeline.cli", *map(str, args)]


def _run(argv, env):
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv[2:])} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}


def _captured(out, name, plan, args, env):
    """Run `btfdome simulate` and `btfdome capture --plan PLAN` beside it; returns the capture's result."""
    link, drop = out / f"{name}.link", out / f"{name}-drop"
    sim = [
        "simulate",
        "--link",
        link,
        "--drop-dir",
        drop,
        "--measurement",
        out / "truth.zarr",
        "--camera-size",
        args.camera,
    ]
    if plan == "flatfield":
        sim += ["--flat-radiance", FLAT_RADIANCE]
    dome = subprocess.Popen(_btfdome(*sim), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if not dome.stdout.readline():
            raise SystemExit(f"btfdome simulate did not start:\n{dome.stderr.read()[-3000:]}")
        capture = [
            "capture",
            "--port",
            link,
            "--drop-dir",
            drop,
            "--plan",
            plan,
            "--sampling",
            args.sampling,
            "--brackets",
            args.brackets if plan == "measurement" else 1,
            "--exposure-us",
            args.exposure_us,
            "--session",
            out / name,
            "--json",
        ]
        return _run(_btfdome(*capture), env)
    finally:
        dome.send_signal(signal.SIGTERM)
        dome.communicate(timeout=DOME_START_S)


def _calibration(out, args, holder):
    """calibration.json with the simulated dome cameras' true intrinsics and board poses."""
    width, height = (int(v) for v in args.camera.split("x"))
    views = sampling(args.sampling).directions
    cams = dome_cameras(dome1_geometry(), views, width=width, height=height, holder=holder)
    path = out / "calibration.json"
    update_calibration(
        path,
        "camera",
        {
            "image_size": [width, height],
            "camera_matrix": cams[0].K.tolist(),
            "distortion": cams[0].distortion.tolist(),
        },
    )
    Rb, tb = holder.board_to_world()
    poses = {
        f"cam{i:03d}": {"R": (c.R @ Rb).tolist(), "t": (1000.0 * (c.R @ tb + c.t)).tolist()} for i, c in enumerate(cams)
    }
    update_calibration(path, "extrinsics", poses)
    return path


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sampling", default="dome1", help="the dome's views and lights (default dome1, 151 x 151)")
    parser.add_argument("--texels", type=int, default=16, help="sample size in texels, square (default 16)")
    parser.add_argument("--camera", default="240x180", help="dome camera WIDTHxHEIGHT (default 240x180)")
    parser.add_argument("--brackets", type=int, default=1, help="exposures per shot (default 1)")
    parser.add_argument("--exposure-us", type=int, default=EXPOSURE_US, help=f"exposure (default {EXPOSURE_US})")
    parser.add_argument("--family", default="wood", help="material family (default wood)")
    parser.add_argument("--components", type=int, default=64, help="compression components k (default 64)")
    parser.add_argument("--limit-mb", type=float, default=2048.0, help="peak per stage to stay within (MB)")
    parser.add_argument("--out", help="folder to keep the session in (default: a temporary one)")
    parser.add_argument("--truth", help="an existing truth measurement (of --sampling, --texels) instead of rendering")
    args = parser.parse_args()
    env = {**os.environ, "BTFDOME_PROGRESS": "0"}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    n = len(sampling(args.sampling))
    with tempfile.TemporaryDirectory(prefix="session-memory-") as scratch:
        out = Path(args.out or scratch)
        out.mkdir(parents=True, exist_ok=True)
        rows = []

        def stage(name, count, fn):
            start = time.perf_counter()
            try:
                with PeakMemory() as peak:
                    return fn()
            finally:  # a failed stage still reports how far its memory went
                rows.append((name, count, time.perf_counter() - start, peak.peak_mb))
                print(f"{name}: {rows[-1][2]:.1f} s, peak {peak.peak_mb:.0f} MB", file=sys.stderr, flush=True)

        size = f"{args.texels}x{args.texels}"
        if args.truth:
            (out / "truth.zarr").symlink_to(Path(args.truth).resolve())
        else:
            material = ["material", "--family", args.family, "--size", size, "--sampling", args.sampling]
            stage(
                "material (render the truth)",
                n * n,
                lambda: _run(_btfdome(*material, "--out", out / "truth.zarr", "--json"), env),
            )
        pitch = Measurement(out / "truth.zarr").texel_pitch_mm
        holder = holder_for((args.texels * pitch, args.texels * pitch))
        stage("capture flat field (simulate + capture)", n, lambda: _captured(out, "flat", "flatfield", args, env))
        stage(
            "capture sample (simulate + capture)",
            n * n * args.brackets,
            lambda: _captured(out, "session", "measurement", args, env),
        )
        calibration = _calibration(out, args, holder)
        assemble = [
            "assemble",
            out / "session",
            "--calibration",
            calibration,
            "--flat-session",
            out / "flat",
            "--flat-radiance",
            FLAT_RADIANCE,
            "--texels",
            size,
            "--pitch-mm",
            pitch,
            "--squares",
            f"{holder.squares[0]}x{holder.squares[1]}",
            "--square-mm",
            holder.square_mm,
            "--out",
            out / "sample.zarr",
            "--json",
        ]
        stage("assemble", n * n + n, lambda: _run(_btfdome(*assemble), env))
        compress = ["compress", out / "sample.zarr", "--components", args.components, "--out", out / "sample.btf"]
        stage("compress", n * n, lambda: _run(_btfdome(*compress, "--json"), env))
    print(
        f"machine: {machine()}; {args.sampling} ({n} x {n}), {args.brackets} bracket(s), {size} texels, "
        f"{args.camera} px cameras, {args.family}"
    )
    print("| stage | shots or images | wall s | peak MB (process tree) |")
    print("|---|---|---|---|")
    for name, count, seconds, peak in rows:
        print(f"| {name} | {count} | {seconds:.1f} | {peak:.0f} |")
    worst = max(r[3] for r in rows)
    print(
        f"every stage within {args.limit_mb:.0f} MB: {'yes' if worst <= args.limit_mb else 'no'} (worst {worst:.0f} MB)"
    )
    return 0 if worst <= args.limit_mb else 1


if __name__ == "__main__":
    sys.exit(main())
