"""The README's picture of the viewer: a real screenshot of the page in headless Chromium.

A simulated wood measurement (256 x 256 texels, dome1-25 views and lights) compressed at k = 32 and at
k = 4, shown side by side on a cylinder. Writes docs/images/viewer.png (or --out).
Usage: python benchmarks/viewer_screenshot.py [--out docs/images/viewer.png] [--scratch DIR]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import scratch_folder  # noqa: E402
from acquisition.measurement import Measurement  # noqa: E402
from btfcore.directions import sampling  # noqa: E402
from simulators.materials import render_measurement  # noqa: E402
from synthesis.compress import compress  # noqa: E402
from viewer import ViewerServer, prepare, site_files  # noqa: E402
from viewer.browser import headless_chromium, wait_ready  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STATE = "?geometry=cylinder&view=20,15&light=40,60&size=400&exposure=auto&btf=0&compare=side&with=1"


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "images" / "viewer.png"))
    ap.add_argument("--scratch", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args()
    scratch = scratch_folder(args.scratch)
    dirs = sampling("dome1-25").directions
    measurement = scratch / "wood.zarr"
    if not measurement.exists():
        render_measurement("wood", (256, 256), dirs, dirs, measurement, seed=2, progress=False)
    btfs = []
    for k in (32, 4):
        path = scratch / f"wood-k{k}.btf"
        if not path.exists():
            compress(Measurement(measurement), path, components=k, progress=False)
        btfs.append(prepare(path, progress=False))
    driver = headless_chromium()
    try:
        driver.set_window_size(840, 740)
        with ViewerServer(site_files(btfs)) as server:
            driver.get(server.url + STATE)
            wait_ready(driver, timeout=300)
            Path(args.out).write_bytes(driver.get_screenshot_as_png())
    finally:
        driver.quit()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
