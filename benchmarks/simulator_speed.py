"""Time the simulated dome cameras and the outside camera, optionally against an earlier commit.

Usage: python benchmarks/simulator_speed.py [--dome-camera 640x480 --outside-camera 960x720 --lights 2
       --photos 2 --compare REF]

Dome: every camera of dome1-13 shoots --lights lights (render, expose, write DNG; the first shot of a
camera includes its set-up). Outside: --photos photos of a leather truth (dome1-25, 64x64 texels) with
`photograph_large_sample` and as many board photos with `photograph_board`. Each is measured in a child
process: wall and CPU seconds per shot (imports and the truth's rendering left out, one-time compilation
or cache loading included), and the child's peak resident memory. With --compare REF (a git
commit) the same measurement runs first in a temporary worktree of REF with this environment, then here,
one after the other in this run; the table shows both, and how much faster this tree is.
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from _measure import machine, own_peak_rss_mb, run_script_in_tree, trees_to_compare  # noqa: E402

#: Sample texture of the dome shots: texels and the seed of its uniform random radiance.
TEXTURE_TEXELS = 128
OUTSIDE_TEXELS = 64


def _size(text):
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


def _dome(args, tmp):
    """Shoot the dome cameras; returns (shots, wall s, CPU s)."""
    import numpy as np

    from btfcore.directions import dome1_geometry, sampling
    from simulators.camera import SensorModel, SimulatedCamera, dome_cameras
    from simulators.dome import holder_for

    width, height = _size(args.dome_camera)
    views = sampling("dome1-13").directions
    holder = holder_for((25.6, 25.6))
    models = dome_cameras(dome1_geometry(), views, width=width, height=height, holder=holder)
    cameras = [SimulatedCamera(f"cam{i:03d}", m, SensorModel(), holder) for i, m in enumerate(models)]
    texture = np.random.default_rng(0).uniform(0.05, 0.5, (TEXTURE_TEXELS, TEXTURE_TEXELS, 3)).astype(np.float32)
    rng = np.random.default_rng(1)
    shots = 0
    wall, cpu = time.perf_counter(), time.process_time()
    for light in views[: args.lights]:
        for i, camera in enumerate(cameras):
            camera.capture(texture, light, 0.02, tmp / f"{i}.dng", rng, overwrite=True)
            shots += 1
    return shots, time.perf_counter() - wall, time.process_time() - cpu


def _outside(args, tmp):
    """Photograph the truth and the board from outside; returns (photos, wall s, CPU s)."""
    from btfcore.directions import sampling
    from simulators.outside import leather_scene, photograph_board, photograph_large_sample

    _, _, holder = leather_scene(tmp, OUTSIDE_TEXELS)
    n = len(sampling("dome1-25"))
    pairs = [(i % n, (7 * i + 3) % n) for i in range(args.photos)]
    size = _size(args.outside_camera)
    wall, cpu = time.perf_counter(), time.process_time()
    photograph_large_sample(
        tmp / "truth.zarr", tmp / "photos", pairs, camera_size=size, seed=1, holder=holder, progress=False
    )
    photograph_board(tmp / "board", holder, camera_size=size, count=args.photos, seed=2, progress=False)
    return 2 * args.photos, time.perf_counter() - wall, time.process_time() - cpu


def _child(args):
    """Measure one part in this process and print its figures as JSON."""
    import simulators

    with tempfile.TemporaryDirectory(prefix="simulator-speed-") as tmp:
        shots, wall, cpu = (_dome if args.child == "dome" else _outside)(args, Path(tmp))
    peak = own_peak_rss_mb()
    print(json.dumps({"shots": shots, "wall_s": wall, "cpu_s": cpu, "peak_mb": peak, "code": simulators.__file__}))


def _measure(tree, part, argv):
    return run_script_in_tree(__file__, tree, [*argv, "--child", part], part)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dome-camera", default="640x480", help="dome camera WIDTHxHEIGHT (default 640x480)")
    parser.add_argument("--outside-camera", default="960x720", help="outside camera WIDTHxHEIGHT (default 960x720)")
    parser.add_argument("--lights", type=int, default=2, help="shots per dome camera (default 2)")
    parser.add_argument("--photos", type=int, default=2, help="outside photos, and as many board photos (default 2)")
    parser.add_argument("--compare", metavar="REF", help="git commit to measure as well, in a temporary worktree")
    parser.add_argument("--child", choices=("dome", "outside"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(args)
    argv = [
        "--dome-camera",
        args.dome_camera,
        "--outside-camera",
        args.outside_camera,
        "--lights",
        str(args.lights),
        "--photos",
        str(args.photos),
    ]
    with trees_to_compare(ROOT, args.compare, "simulator-speed-ref-") as trees:
        results = {(name, part): _measure(tree, part, argv) for name, tree in trees for part in ("dome", "outside")}
    print(
        f"machine: {machine()}; dome1-13 cameras {args.dome_camera} px x {args.lights} lights, "
        f"{args.photos} outside + {args.photos} board photos {args.outside_camera} px"
    )
    print("| code | part | shots | wall s per shot | CPU s per shot | peak MB |")
    print("|---|---|---|---|---|---|")
    for (name, part), r in results.items():
        n = r["shots"]
        print(f"| {name} | {part} | {n} | {r['wall_s'] / n:.3f} | {r['cpu_s'] / n:.3f} | {r['peak_mb']:.0f} |")
    if args.compare:
        for part in ("dome", "outside"):
            before, after = results[(args.compare, part)], results[("this tree", part)]
            print(
                f"{part}: {before['cpu_s'] / after['cpu_s']:.1f} x less CPU time, "
                f"{before['wall_s'] / after['wall_s']:.1f} x less wall time"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
