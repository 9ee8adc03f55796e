"""CPU time per shot of the demo's capture stage, split between the simulated dome and the capture client.

Usage: python benchmarks/capture_speed.py [--lights 2 --camera 1600x1200 --brackets 2 --profile 25
       --compare REF]

The demo's capture (`pipeline.demo._on_simulated_dome`): a 128x128 wood sample (`render_measurement`,
dome1-13, seed 1: the demo's sample truth at size "paper") on the simulated dome, whose firmware, link
and cameras run as threads of the capture's own process; `acquisition.capture_stage.capture` takes
every camera's shots under the first --lights lights (a constraint plan of all views x those lights)
at the demo's --brackets exposures. Measured in a child process: wall and CPU seconds per shot, the
CPU of the simulator's threads (`simulated-cameras*`, `simulated-dome`, from /proc before the dome
stops) and the rest, the client's (main thread and verifier), after a small capture that compiles or loads
the numba kernels (a fresh worktree has no cache); and the camera thread's own CPU (`simulated-cameras`,
which renders and exposes a shot's first row block while the worker threads do the others): the longest
path of a shot, which bounds the wall time on a quiet machine. With --profile N the child also runs
cProfile on every thread (thread CPU time as its clock) and prints the N functions of most own CPU
per shot, by thread. With --compare REF (a git commit) the same child runs first in a temporary
worktree of REF with this environment, then here, in this run (same load); the table shows both.
"""

import argparse
import cProfile
import json
import os
import pstats
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from _measure import machine, run_script_in_tree, table, trees_to_compare  # noqa: E402

SAMPLE_TEXELS = 128
SAMPLING = "dome1-13"
EXPOSURE_US = 20000
#: Name prefixes of the simulator's threads (`simulators.dome`: the camera rig's `JobThread`,
#: `simulators.link.PtyLink`; `simulators._threads`: the cameras' worker threads, if the code has them).
SIMULATOR_THREADS = ("simulated-cameras", "simulated-dome")
#: The camera rig's thread alone (`simulators.dome._CameraRig`).
CAMERA_THREAD = "simulated-cameras"


def _threads_cpu_s():
    """{thread: CPU seconds (user + system) so far} of this process's live threads."""
    tick = os.sysconf("SC_CLK_TCK")
    cpu = {}
    for thread in threading.enumerate():
        fields = Path(f"/proc/self/task/{thread.native_id}/stat").read_text().rsplit(")", 1)[1].split()
        cpu[thread] = (int(fields[11]) + int(fields[12])) / tick
    return cpu


def _cpu_since(before, after, keep):
    """CPU seconds from `before` to `after` (`_threads_cpu_s`) of the threads whose name `keep` accepts."""
    return sum(s - before.get(t, 0.0) for t, s in after.items() if keep(t.name))


def _profile_threads(profiles):
    """Profile every thread started from now on with its own `cProfile.Profile` (thread CPU clock)."""

    def start(*_):
        profile = cProfile.Profile(time.thread_time)
        profiles.append((threading.current_thread().name, profile))
        profile.enable()

    threading.setprofile(start)


def _capture(tmp, args, profiles):
    """Run the capture (after a small one that compiles or loads the numba kernels); returns (shots, wall s,
    CPU s, simulator CPU s, camera thread CPU s)."""
    from acquisition.capture_stage import CaptureParams, capture
    from btfcore.directions import sampling
    from simulators.dome import RenderedShots, SimulatedDome
    from simulators.materials import render_measurement

    dirs = sampling(SAMPLING).directions
    truth = tmp / "sample-truth.zarr"
    size = (SAMPLE_TEXELS, SAMPLE_TEXELS)
    render_measurement("wood", size, dirs, dirs, truth, seed=1, sampling_name=SAMPLING, progress=False)
    width, height = (int(v) for v in args.camera.lower().split("x"))

    def params(lights, brackets):
        pairs = tuple((tuple(v), tuple(light)) for light in dirs[:lights] for v in dirs)
        return CaptureParams(
            plan="constraints", pairs=pairs, brackets=brackets, exposure_us=EXPOSURE_US, command_timeout_s=0.5
        )

    with SimulatedDome(RenderedShots(truth, camera_size=(160, 120)), tmp / "warm-drop") as dome:
        capture(params(1, 1), dome.port, tmp / "warm-drop", tmp / "warm-session")
    if args.profile:
        _profile_threads(profiles)
        main = cProfile.Profile(time.thread_time)
        profiles.append(("MainThread", main))
        main.enable()
    # the cameras' worker threads outlive a dome: leave out what they spent on the small capture
    before = _threads_cpu_s()
    wall, cpu = time.perf_counter(), time.process_time()
    source = RenderedShots(truth, camera_size=(width, height))
    with SimulatedDome(source, tmp / "drop") as dome:
        result, _ = capture(params(args.lights, args.brackets), dome.port, tmp / "drop", tmp / "session")
        after = _threads_cpu_s()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if args.profile:
        main.disable()
        threading.setprofile(None)
    simulator_cpu = _cpu_since(before, after, lambda name: name.startswith(SIMULATOR_THREADS))
    return result["shots"], wall, cpu, simulator_cpu, _cpu_since(before, after, lambda name: name == CAMERA_THREAD)


def _top(profiles, shots, n):
    """The `n` functions of most own CPU per shot, per thread name: [(thread, function, ms per shot)]."""
    rows = []
    for name in dict(profiles):
        stats = pstats.Stats(*[p for t, p in profiles if t == name])
        entries = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:n]
        for (file, line, func), (_, calls, tottime, _, _) in entries:
            where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if line else file
            rows.append([name, f"{func} ({where})", calls, f"{1000 * tottime / shots:.1f}"])
    return rows


def _child(args):
    import simulators

    profiles = []
    with tempfile.TemporaryDirectory(prefix="capture-speed-") as tmp:
        shots, wall, cpu, sim, camera = _capture(Path(tmp), args, profiles)
    out = {"shots": shots, "wall_s": wall, "cpu_s": cpu, "simulator_cpu_s": sim, "camera_thread_cpu_s": camera}
    out["code"] = simulators.__file__
    if args.profile:
        out["top"] = _top(profiles, shots, args.profile)
    print(json.dumps(out))


def _measure(tree, argv):
    return run_script_in_tree(__file__, tree, [*argv, "--child"], "capture")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lights", type=int, default=2, help="lights of dome1-13 to shoot (default 2)")
    parser.add_argument("--camera", default="1600x1200", help="dome camera WIDTHxHEIGHT (default 1600x1200)")
    parser.add_argument("--brackets", type=int, default=2, help="exposures per light (default 2)")
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="print the N top functions per thread")
    parser.add_argument("--compare", metavar="REF", help="git commit to measure as well, in a temporary worktree")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(args)
    argv = ["--lights", str(args.lights), "--camera", args.camera, "--brackets", str(args.brackets)]
    argv += ["--profile", str(args.profile)]
    with trees_to_compare(ROOT, args.compare, "capture-speed-ref-") as trees:
        results = {name: _measure(tree, argv) for name, tree in trees}
    print(
        f"machine: {machine()}; date {time.strftime('%Y-%m-%d')}; {SAMPLING} cameras {args.camera} px, "
        f"{args.lights} lights x {args.brackets} brackets, cProfile {'on' if args.profile else 'off'}\n"
    )
    rows = []
    for name, r in results.items():
        n = r["shots"]
        sim, client = r["simulator_cpu_s"] / n, (r["cpu_s"] - r["simulator_cpu_s"]) / n
        per_shot = (r["wall_s"] / n, r["cpu_s"] / n, sim, r["camera_thread_cpu_s"] / n, client)
        rows.append([name, n, *(f"{v:.3f}" for v in per_shot)])
    heads = ["wall s/shot", "CPU s/shot", "simulator CPU s/shot", "camera thread CPU s/shot", "client CPU s/shot"]
    print(table(["code", "shots", *heads], rows))
    for name, r in results.items():
        if "top" in r:
            print(f"\n{name}: own CPU per shot by thread (cProfile, thread CPU clock)\n")
            print(table(["thread", "function", "calls", "ms/shot"], r["top"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
