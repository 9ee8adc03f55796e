"""Simulated photographs of a whole large sample from outside the dome: the constraint photos and the board
photos that `btfdome rectify` and `btfdome calibrate camera` take, as the demo and `btfdome photograph`
make them (`simulators.outside` renders; the nominal pairs come from `synthesis.constraints`).
"""

import shutil
from pathlib import Path

import numpy as np

from acquisition.measurement import Measurement, MeasurementWriter
from btfcore.directions import to_theta_phi
from simulators.dome import holder_for
from simulators.materials import TEXEL_PITCH_MM
from simulators.outside import DISTANCE_FACTOR, photograph_board, photograph_large_sample
from synthesis.constraints import extract_constraints

__all__ = ["photograph_sample", "crop_measurement", "holder_dict"]


def holder_dict(holder):
    """The board of a `SampleHolder` as the run configuration's [constraints.holder] takes it."""
    return {
        "squares": list(holder.squares),
        "square_mm": holder.square_mm,
        "marker_mm": holder.marker_mm,
        "dictionary": holder.dictionary,
    }


def _nominal(view, light):
    return "/".join(",".join(f"{float(a):.4f}" for a in to_theta_phi(np.asarray(d))) for d in (view, light))


def photograph_sample(
    truth_path,
    out_dir,
    *,
    kind,
    camera_size,
    board_photos,
    seed,
    distance_factor=DISTANCE_FACTOR,
    progress=True,
):
    """Photograph the large sample `truth_path` (a measurement) at the nominal pairs of a `kind` constraint
    set (`synthesis.constraints.extract_constraints`, e.g. random10) into `out_dir`/photos, and its board
    alone `board_photos` times into `out_dir`/board. Returns what rectify needs: {photos, nominal,
    light_positions, calibration_photos, holder}, paths as strings, in the run configuration's terms."""
    out_dir = Path(out_dir)
    truth = Measurement(truth_path)
    pitch = truth.texel_pitch_mm or TEXEL_PITCH_MM
    ideal = extract_constraints(truth, kind, seed=seed, progress=False)
    pairs = [(c.view, c.light) for c in ideal.constraints if c.light is not None]
    holder = holder_for((truth.width * pitch, truth.height * pitch))
    for name in ("photos", "board"):
        if (out_dir / name).exists():
            shutil.rmtree(out_dir / name)  # an interrupted attempt: photograph again
    shots = photograph_large_sample(
        truth_path,
        out_dir / "photos",
        pairs,
        camera_size=camera_size,
        seed=seed,
        holder=holder,
        distance_factor=distance_factor,
        progress=progress,
    )
    boards = photograph_board(
        out_dir / "board",
        holder,
        camera_size=camera_size,
        count=board_photos,
        seed=seed + 1,
        distance_factor=distance_factor,
        progress=progress,
    )
    return {
        "photos": [str(s["path"]) for s in shots],
        "nominal": [_nominal(s["nominal_view"], s["nominal_light"]) for s in shots],
        "light_positions": ["flash" if s["flash"] else s["light_pos_m"] for s in shots],
        "calibration_photos": [str(p) for p in boards],
        "holder": holder_dict(holder),
    }


def crop_measurement(source, region, out):
    """`region` (`acquisition.measurement.Region`) of the measurement `source` as a measurement at `out`
    (e.g. the measured sample's truth, cut from the large sample's), written one view at a time."""
    m = Measurement(source)
    region.check_inside(m.height, m.width, f"{source}")
    rows, cols = region.slices
    with MeasurementWriter(
        out,
        m.view_dirs,
        m.light_dirs,
        (region.h, region.w),
        texel_pitch_mm=m.texel_pitch_mm,
        provenance={"crop_of": str(source), "region": region.as_list()},
        overwrite=True,
    ) as w:
        for v in range(m.n_views):
            w.write_view(v, m.radiance[v, :, rows, cols])
