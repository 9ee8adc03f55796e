"""Benchmark: memory tile by tile of the tiled enlargement (issue 16, point 5), in this process.

A leather truth of 96x96 texels (dome1-13), its centre 48x48 compressed at k = 32, random10 constraints
grown by mirroring to --size texels a side; `enlarge --stages full --tile 48 --halo 16` from the set read
by `windowed_constraint_set`, as `btfdome enlarge` reads it in tiles. A thread watches the output's
chunks (a tile's chunks appear when it is written) and prints, per tile, the CPU seconds since the last,
the resident memory (VmRSS, VmHWM) and the memory Python and numpy hold (tracemalloc: now, and the peak
since the last tile): flat rows mean memory does not grow from tile to tile.
Usage: python benchmarks/tile_memory.py [--size 288] [--out DIR]
"""

import argparse
import sys
import threading
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, scratch_folder, table  # noqa: E402
from acquisition.measurement import Measurement, Region  # noqa: E402
from btfcore.directions import sampling  # noqa: E402
from simulators.materials import render_measurement  # noqa: E402
from synthesis.btf import CompressedBTF  # noqa: E402
from synthesis.compress import compress  # noqa: E402
from synthesis.constraints import (  # noqa: E402
    ConstraintSet,
    extract_constraints,
    windowed_constraint_set,
    write_constraint_set,
)
from synthesis.enlarge import EnlargeParams, enlarge  # noqa: E402

TRUTH, SAMPLE, TILE, HALO = 96, 48, 48, 16
#: Seconds between two looks at the output's chunks.
POLL_S = 0.05


def _status_mb(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith(key))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=288, help="output side in texels (a multiple of 48)")
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args()
    d = scratch_folder(args.out)
    n = args.size
    dome = sampling("dome1-13").directions
    render_measurement("leather", (TRUTH, TRUTH), dome, dome, d / "truth.zarr", seed=5, progress=False)
    truth = Measurement(d / "truth.zarr")
    at = (TRUTH - SAMPLE) // 2
    compress(truth, d / "sample.btf", components=32, region=Region(at, at, SAMPLE, SAMPLE), progress=False)
    cset = extract_constraints(truth, "random10", seed=1, progress=False)
    pad = ((n - TRUTH) // 2, n - TRUTH - (n - TRUTH) // 2)
    grown = [replace(c, image=np.pad(c.image, (pad, pad, (0, 0)), mode="symmetric")) for c in cset.constraints]
    write_constraint_set(d / "c", ConstraintSet((n, n), grown))
    out = d / "out.btf"
    rows, done = [], threading.Event()

    def watch():
        seen, last_cpu = 0, time.process_time()
        while not done.wait(POLL_S):
            # tiles of 48 have chunks of 48 (synthesis.enlarge._chunk): one chunk file per tile written
            written = sum(1 for _ in d.glob(".out.btf.partial-*/SV/c/*/*/*"))
            if written > seen:
                seen = written
                now, peak = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
                cpu = time.process_time()
                rows.append(
                    [seen, f"{cpu - last_cpu:.1f}", f"{_status_mb('VmRSS'):.0f}", f"{_status_mb('VmHWM'):.0f}"]
                    + [f"{now / 2**20:.1f}", f"{peak / 2**20:.1f}"]
                )
                last_cpu = cpu

    tracemalloc.start()
    watcher = threading.Thread(target=watch, daemon=True)
    with windowed_constraint_set(d / "c", out) as windowed:
        watcher.start()
        r = enlarge(
            CompressedBTF(d / "sample.btf"),
            windowed,
            out,
            size=(n, n),
            sample_at=((n - SAMPLE) // 2,) * 2,
            params=EnlargeParams(tile=TILE, halo=HALO),
            progress=False,
            overwrite=True,
        )
    done.set()
    watcher.join()
    tracemalloc.stop()
    print(f"tile_memory, {machine()}; {n}x{n} from {SAMPLE}x{SAMPLE} leather, k=32, random10, full, {r['tiles']} tiles")
    headers = ["tiles written", "CPU s since last", "VmRSS MB", "VmHWM MB", "traced MiB", "traced peak MiB"]
    print(table(headers, rows))


if __name__ == "__main__":
    main()
