"""Benchmark: compression time and memory as the measurement grows (about 2, 8 and 32 GB on disk).

For each size, renders a simulated wood measurement at dome1-25 (625 pairs),
then compresses it with k = 64 (randomized, streaming) twice, in child
processes: on local threads, and on a dask.distributed LocalCluster of 2
worker processes with 1 thread each (`btfdome compress --scheduler`). Reports
wall time, seconds per GB, peak resident memory of the compressing process
and of each worker (target: at most 2 GB each), and how closely the two
runs' singular values agree. Each measurement is deleted before the next.
Usage: python benchmarks/compress_scaling.py [--out DIR] [--sizes 544,1088,2176] [--executors local,distributed]
"""

import argparse
import shutil
import sys
from datetime import date
from pathlib import Path

import numpy as np
from distributed import Client, LocalCluster

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import du_bytes, machine, own_peak_rss_mb, run_btfdome, scratch_folder, table  # noqa: E402

TARGET_RSS_MB = 2048.0
#: The workers' own limit: above the target, so that a breach is measured rather than killed.
WORKER_MEMORY_LIMIT = "4GiB"


def _distributed_compress(m, b):
    """Compress on a fresh 2-worker LocalCluster; returns seconds, client RSS, worker RSS list, stats."""
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", memory_limit=WORKER_MEMORY_LIMIT
        ) as cluster,
        Client(cluster) as client,
    ):
        seconds, rss, stats = run_btfdome(
            "compress", m, "--components", 64, "--scheduler", cluster.scheduler_address, "--out", b, "--overwrite"
        )
        workers = sorted(client.run(own_peak_rss_mb).values())
    return seconds, rss, workers, stats


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--sizes", default="544,1088,2176", help="square sizes in texels, comma-separated")
    ap.add_argument("--sampling", default="dome1-25")
    ap.add_argument(
        "--executors",
        default="local,distributed",
        help="which runs to make per size: local (threads), distributed (LocalCluster), or both",
    )
    args = ap.parse_args()
    executors = set(args.executors.split(","))
    if executors - {"local", "distributed"}:
        ap.error(f"--executors takes local, distributed or both, not '{args.executors}'")
    scratch = scratch_folder(args.out)
    headers = [
        "texels",
        "GB on disk",
        "executor",
        "seconds",
        "s per GB",
        "peak RSS MB (process)",
        "peak RSS MB per worker",
        f"<= {TARGET_RSS_MB:.0f} MB",
        "singular values rel. diff",
    ]
    rows = []
    print(f"compress_scaling, {date.today()}, {machine()}", flush=True)
    for size in (int(s) for s in args.sizes.split(",")):
        m, b = scratch / f"m{size}.zarr", scratch / f"m{size}.btf"
        render_s, _, _ = run_btfdome(
            "material",
            "--family",
            "wood",
            "--size",
            f"{size}x{size}",
            "--sampling",
            args.sampling,
            "--out",
            m,
            "--overwrite",
        )
        gb = du_bytes(m) / 1e9
        print(f"{size}x{size}: rendered {gb:.2f} GB on disk in {render_s:.0f} s", flush=True)
        local = None
        if "local" in executors:
            local_s, local_rss, local = run_btfdome("compress", m, "--components", 64, "--out", b, "--overwrite")
            ok = "yes" if local_rss <= TARGET_RSS_MB else "NO"
            rows.append(
                [
                    f"{size}x{size}",
                    f"{gb:.2f}",
                    local["executor"],
                    f"{local_s:.0f}",
                    f"{local_s / gb:.1f}",
                    f"{local_rss:.0f}",
                    "",
                    ok,
                    "",
                ]
            )
            print(table(headers, rows[-1:]), flush=True)
        if "distributed" in executors:
            dist_s, dist_rss, workers, dist = _distributed_compress(m, b)
            diff = ""
            if local is not None:
                s_local, s_dist = np.array(local["singular_values"]), np.array(dist["singular_values"])
                diff = f"{float(np.abs(s_dist - s_local).max() / s_local[0]):.1e}"
            ok = "yes" if max(workers + [dist_rss]) <= TARGET_RSS_MB else "NO"
            rows.append(
                [
                    f"{size}x{size}",
                    f"{gb:.2f}",
                    "dask.distributed, 2 workers x 1 thread",
                    f"{dist_s:.0f}",
                    f"{dist_s / gb:.1f}",
                    f"{dist_rss:.0f}",
                    " / ".join(f"{w:.0f}" for w in workers),
                    ok,
                    diff,
                ]
            )
            print(table(headers, rows[-1:]), flush=True)
        shutil.rmtree(m, ignore_errors=True)
        shutil.rmtree(b, ignore_errors=True)
    print(table(headers, rows))
    shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
