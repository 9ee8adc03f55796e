"""Benchmark: the browser viewer on a compressed BTF of N x N texels, k = 64, Dome I's 151 x 151 directions.

Measures the server's preparation (reading SV, its pyramid, the lookups; half floats of a level are made when
the page asks for it), then in headless Chromium with software WebGL2 (SwiftShader), from the page's
navigation: the first frame (the coarsest SV level, at a quarter of the resolution), the page opened (the
first complete frame of a 512 x 512 plane from the SV level that matches it) and the full resolution
(`lod=0`, the time after opening); the frame time of redraws (plane: the shared-directions program; plane
with `shader=pixel` and the sphere: per pixel); then the same from the BTF's static export
(`btfdome view --export DIR`, served again by `btfdome view DIR`: no preparation).
Target (issue 17): a 2048 x 2048 BTF opens within 10 s on the 2-core machine.
Usage: python benchmarks/viewer_speed.py [--sizes 512,2048] [--out DIR]
"""

import argparse
import os
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import machine, scratch_folder, table  # noqa: E402
from btfcore.directions import sampling  # noqa: E402
from synthesis.btf import BTFWriter  # noqa: E402
from viewer import ViewerServer, export_site, prepare, read_site, site_files  # noqa: E402
from viewer.browser import headless_chromium, wait_ready  # noqa: E402

COMPONENTS = 64
TARGET_OPEN_SECONDS = 10.0


def make_btf(path, size, seed=0):
    """A BTF with smooth random eigen-textures and random eigen-ABRDFs of decaying weight."""
    if path.exists():
        return path
    rng = np.random.default_rng(seed)
    dirs = sampling("dome1").directions
    u = rng.normal(size=(len(dirs), len(dirs), 3, COMPONENTS)).astype(np.float32) / (1 + np.arange(COMPONENTS))
    u[..., 0] = -2.0
    tile = 256
    with BTFWriter(path, u, (size, size), dirs, dirs, 1e-3, tile=tile) as w:
        for r in range(0, size, tile):
            for c in range(0, size, tile):
                w.SV[:, r : r + tile, c : c + tile] = rng.normal(size=(COMPONENTS, tile, tile)).astype(np.float32)
    return path


def _browser_cpu(driver):
    """CPU seconds (user + system) used so far by the browser and its helper processes."""
    root = psutil.Process(driver.service.process.pid)
    total = 0.0
    for p in [root, *root.children(recursive=True)]:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


QUERY = "?geometry=plane&view=30,0&light=45,90&size=512&btf=0"


def _open(driver, url):
    """Open the page; (first frame s, opened s, browser CPU s until opened), counted from its navigation."""
    cpu0 = _browser_cpu(driver)
    driver.get(url)
    wait_ready(driver, timeout=600)
    timing = driver.execute_script("return window.btfdomeTiming")
    return timing["first_frame_ms"] / 1e3, timing["load_ms"] / 1e3, _browser_cpu(driver) - cpu0


def _frame_ms(driver, query):
    driver.execute_script("window.btfdomeSet(arguments[0])", query)
    wait_ready(driver, timeout=600)
    return driver.execute_script("return window.btfdomeBench(1)")


def measure(driver, path):
    """Seconds (wall and CPU) to prepare, to the first frame, to the page opened and to the full resolution;
    frame times; the same from the static export."""
    cpu0, t0 = time.process_time(), time.perf_counter()
    prepared = prepare(path, progress=False)
    prep, prep_cpu = time.perf_counter() - t0, time.process_time() - cpu0
    with ViewerServer(site_files([prepared])) as server:
        first, opened, browser_cpu = _open(driver, server.url + QUERY)
        driver.execute_script("window.btfdomeSet(arguments[0])", QUERY + "&lod=0")
        wait_ready(driver, timeout=600)
        full = driver.execute_script("return window.btfdomeTiming")["load_ms"] / 1e3
        frames = [_frame_ms(driver, QUERY), _frame_ms(driver, QUERY + "&shader=pixel")]
        frames.append(_frame_ms(driver, QUERY.replace("plane", "sphere")))
        site = path.with_suffix(".site")
        export_site([prepared], site, overwrite=True)
    # Served again from the export: no preparation, only reading its files.
    t2 = time.perf_counter()
    files = read_site(site)
    site_read = time.perf_counter() - t2
    with ViewerServer(files) as server:
        site_first, site_opened, _ = _open(driver, server.url + QUERY)
    return {
        "mb": sum(len(b) for b in prepared.files.values()) / 1e6,
        "levels": len(prepared.meta["levels"]),
        "prep": prep,
        "prep_cpu": prep_cpu,
        "first": prep + first,
        "opened": prep + opened,
        "browser_cpu": browser_cpu,
        "full": prep + opened + full,
        "site_first": site_read + site_first,
        "site_opened": site_read + site_opened,
        "frames": frames,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--sizes", default="512,2048")
    args = ap.parse_args()
    scratch = scratch_folder(args.out)
    rows = []
    driver = headless_chromium()
    try:
        for size in (int(s) for s in args.sizes.split(",")):
            path = make_btf(scratch / f"random{size}.btf", size)
            m = measure(driver, path)
            rows.append(
                [
                    f"{size}x{size}",
                    f"{m['mb']:.0f}",
                    m["levels"],
                    f"{m['prep']:.1f} ({m['prep_cpu']:.1f})",
                    f"{m['first']:.1f}",
                    f"{m['opened']:.1f} ({m['browser_cpu']:.1f})",
                    f"{m['full']:.1f}",
                    f"{m['site_first']:.1f}",
                    f"{m['site_opened']:.1f}",
                    *(f"{ms:.0f}" for ms in m["frames"]),
                ]
            )
    finally:
        driver.quit()
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"load average at the end (1, 5, 15 min): {load}")
    print(
        f"{machine()}, headless Chromium (SwiftShader WebGL2), k = {COMPONENTS}, 151 x 151 directions, {date.today()}"
    )
    print(
        table(
            [
                "texels",
                "served MB",
                "SV levels",
                "prepare s (CPU s)",
                "first frame s",
                "opened s (browser CPU s)",
                "full resolution s",
                "from its export: first frame s",
                "from its export: opened s",
                "frame ms (plane 512^2)",
                "frame ms (plane 512^2, shader=pixel)",
                "frame ms (sphere 512^2)",
            ],
            rows,
        )
    )
    print(f"target: open within {TARGET_OPEN_SECONDS:.0f} s")


if __name__ == "__main__":
    main()
