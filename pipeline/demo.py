"""The demo: what exists of the pipeline, on simulated data, into one folder.

For now (issue 2): a simulated material measurement, its compression,
the ABRDF error of the compression, renders of measurement and compressed
BTF side by side at top and grazing light, and a picture of every family
under top and grazing light showing self-shadowing.
"""

import json
import time
from pathlib import Path

import numpy as np

from acquisition.dome import from_theta_phi, sampling
from acquisition.images import write_png
from acquisition.measurement import Measurement
from simulators.materials import FAMILIES, MaterialRenderer, render_measurement, surface_maps
from synthesis.btf import CompressedBTF
from synthesis.compress import compress
from synthesis.evaluate import abrdf_rmse
from synthesis.render import auto_exposure, render_flat, tonemap

__all__ = ["run_demo", "DEMO_SIZES"]

#: Texels of the demo material per --size.
DEMO_SIZES = {"small": (128, 128), "paper": (256, 256)}
DEMO_SAMPLING = "dome1-25"
#: (view, light) as (theta, phi) degrees for the side-by-side renders.
DEMO_RENDERS = {"top": ((0, 0), (0, 0)), "grazing": ((0, 0), (60, 30)), "oblique": ((30, 15), (30, 195))}


def _row(images, exposure):
    gap = np.full((images[0].shape[0], 4, 3), 255, np.uint8)
    parts = []
    for img in images:
        parts += [tonemap(img, exposure), gap]
    return np.concatenate(parts[:-1], axis=1)


def family_figure(size=(128, 128), seed=1):
    """8-bit picture: one row per family, top light and grazing (75 degree) light, top view."""
    rows = []
    for family in FAMILIES:
        r = MaterialRenderer(surface_maps(family, size, seed), noise=0.0)
        top = r.image(from_theta_phi(0, 0), from_theta_phi(0, 0))
        grazing = r.image(from_theta_phi(0, 0), from_theta_phi(75, 30))
        rows.append(_row([top, grazing * 2.0], auto_exposure(top)))
        rows.append(np.full((4, rows[-1].shape[1], 3), 255, np.uint8))
    return np.concatenate(rows[:-1], axis=0)


def run_demo(out, family="wood", size="small", seed=1, progress=True):
    """Run the demo into folder `out` (created); returns the summary dict also written to summary.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t = time.perf_counter()
    dirs = sampling(DEMO_SAMPLING).directions
    measurement_path = out / f"{family}.zarr"
    render_measurement(family, DEMO_SIZES[size], dirs, dirs, measurement_path, seed=seed,
                       sampling_name=DEMO_SAMPLING, overwrite=True, progress=progress)
    timings["material"] = time.perf_counter() - t
    m = Measurement(measurement_path)
    t = time.perf_counter()
    stats = compress(m, out / f"{family}.btf", components=64, overwrite=True, progress=progress)
    timings["compress"] = time.perf_counter() - t
    btf = CompressedBTF(out / f"{family}.btf")
    t = time.perf_counter()
    error = abrdf_rmse(btf, m, progress=progress)
    timings["evaluate"] = time.perf_counter() - t
    renders = []
    for name, (view, light) in DEMO_RENDERS.items():
        v, l = from_theta_phi(*view), from_theta_phi(*light)
        a, b = render_flat(m, v, l), render_flat(btf, v, l)
        renders.append(_row([a, b, np.abs(a - b) * 10.0], auto_exposure(a)))
        renders.append(np.full((4, renders[-1].shape[1], 3), 255, np.uint8))
    write_png(out / "renders.png", np.concatenate(renders[:-1], axis=0), overwrite=True)
    write_png(out / "materials.png", family_figure(), overwrite=True)
    summary = {
        "family": family,
        "size": list(DEMO_SIZES[size]),
        "sampling": DEMO_SAMPLING,
        "components": stats["components"],
        "abrdf_rmse": error["abrdf_rmse"],
        "relative_error": error["relative"],
        "seconds": timings,
        "files": {
            "measurement": str(measurement_path),
            "btf": str(out / f"{family}.btf"),
            "renders": str(out / "renders.png"),
            "materials": str(out / "materials.png"),
        },
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
