"""Full-resolution reconstruction: a compressed BTF back to a measurement, radiance = exp(U @ SV) - eps.

One task per (view, texel tile) computes all lights of that view over the tile
(n_lights x tile x tile x 3 floats), on local threads or on a dask.distributed
cluster (`client`), whose workers open the BTF by its path; the client writes
the blocks into the measurement as they arrive, in order, a few in flight.
"""

from pathlib import Path

import numpy as np

from acquisition.measurement import MeasurementWriter
from btfcore.progress import progress_bar
from synthesis.btf import CompressedBTF, from_log
from synthesis.distributed import ordered_results

__all__ = ["reconstruct", "reconstruct_block"]


def reconstruct_block(btf_path, view, region):
    """Radiance (n_lights, h, w, 3) float32 of one view over `region` of the BTF at `btf_path` (opened per task;
    `reconstruct`'s caller opened it first and checked its chunks)."""
    btf = CompressedBTF(btf_path, check_chunks=False)
    rows, cols = region.slices
    z = np.asarray(btf.SV[:, rows, cols], np.float32)
    return from_log(np.einsum("lck,khw->lhwc", np.asarray(btf.U[view], np.float32), z), btf.eps)


def reconstruct(btf, out, *, client=None, overwrite=False, progress=True):
    """Write every (view, light) image of `btf` (a CompressedBTF) to the measurement `out`; returns a summary."""
    path = str(Path(btf.path).resolve())
    tiles = btf.tiles()
    items = [(path, v, t) for v in range(btf.n_views) for t in tiles]
    writer = MeasurementWriter(
        out,
        btf.view_dirs,
        btf.light_dirs,
        (btf.height, btf.width),
        texel_pitch_mm=btf.texel_pitch_mm or 1.0,
        color_space=btf.color_space or "linear-rec709",
        provenance={"source": "btfdome reconstruct", "btf": path},
        overwrite=overwrite,
    )
    with writer:
        blocks = ordered_results(reconstruct_block, items, client=client)
        for (_, v, t), block in zip(
            items, progress_bar(blocks, total=len(items), desc="reconstruct", unit="block", enabled=progress)
        ):
            writer.write_block(v, t, block)
    return {
        "out": str(out),
        "views": btf.n_views,
        "lights": btf.n_lights,
        "size": [btf.width, btf.height],
        "executor": "distributed" if client is not None else "local threads",
    }
