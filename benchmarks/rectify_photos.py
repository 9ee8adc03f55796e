"""Accuracy and speed of `btfdome rectify` on simulated outside photos (figures in docs/reprojection.md).

    .venv/bin/python benchmarks/rectify_photos.py --size 64 --camera 640x480 --out /tmp/rectify-bench

Renders a leather truth (dome1-25) of SIZE x SIZE texels, compresses its centre half as the sample,
calibrates the outside camera from 8 simulated board photos, photographs the large sample at the
given pairs (--offset-deg / --light-offset-deg off nominal) and rectifies with and without the
first-order correction; prints the calibration's error against the true K, the registration (texel
RMS), the relative RMSE of each constraint against the ideal one (the truth at the nominal
directions, texel by texel, as in the tests), and where the error comes from: the floor (the
rectified photo against the truth at the actual directions) and the correction's own limit (the
first-order correction applied to the truth at the actual directions, a perfect photo).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from calibration.calibfile import load_calibration
from pipeline.cli import main
from reprojection.geometry import PinholeCamera, TexelGrid
from reprojection.photos import FLASH, SampleBTFModel, rectify_photos
from simulators.outside import DISTANCE_FACTOR, outside_lens, photo_texture, photograph_board, photograph_large_sample
from synthesis.btf import CompressedBTF
from synthesis.constraints import read_constraint_set

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _measure import leather_scene  # noqa: E402

#: (view, light) indices into dome1-25 and what they are.
PAIRS = [(0, 0), (3, 9), (5, 0), (2, 20), (13, 13)]
NAMES = ["top/top flash", "30/30 opposite", "30 view/top light", "30 view/60 light", "60/60 flash"]


def _error(image, mask, ideal):
    ideal = np.asarray(ideal, np.float64)
    m = mask.copy()
    m[:1] = m[-1:] = m[:, :1] = m[:, -1:] = False
    return float(np.sqrt(np.mean((image[m] - ideal[m]) ** 2)) / ideal[m].mean())


def _actual(shot, points):
    """The simulator's actual view and light (H, W, 3) of every texel."""
    out = []
    for position in (shot["camera"].centre, np.asarray(shot["light_pos_m"])):
        d = position - points
        out.append(d / np.linalg.norm(d, axis=-1, keepdims=True))
    return out


def run(size, camera_size, out, offset_deg, light_offset_deg, max_deviation_deg, boards_count, distance_factor):
    out.mkdir(parents=True, exist_ok=True)
    truth, region, holder = leather_scene(out, size)
    at, pitch = region.x, truth.texel_pitch_mm
    for name in ("boards", "shots", "first-order", "none"):
        if (out / name).exists():
            raise SystemExit(f"{out / name} exists; give a fresh --out")
    boards = photograph_board(
        out / "boards",
        holder,
        camera_size=camera_size,
        count=boards_count,
        seed=3,
        distance_factor=distance_factor,
        progress=False,
    )
    assert (
        main(
            [
                "calibrate",
                "camera",
                str(boards[0].parent),
                "--squares",
                f"{holder.squares[0]}x{holder.squares[1]}",
                "--square-mm",
                str(holder.square_mm),
                "--marker-mm",
                str(holder.marker_mm),
                "--out",
                str(out / "calibration.json"),
            ]
        )
        == 0
    )
    cal = load_calibration(out / "calibration.json")
    true_k = outside_lens(holder, camera_size, distance_factor).camera((0.0, 0.0, 1.0)).K
    k = cal.camera_matrix
    print(
        f"intrinsics from {boards_count} board photos: fx {k[0, 0] / true_k[0, 0] - 1:+.5f}, fy "
        f"{k[1, 1] / true_k[1, 1] - 1:+.5f} relative, cx {k[0, 2] - true_k[0, 2]:+.2f}, cy "
        f"{k[1, 2] - true_k[1, 2]:+.2f} px"
    )
    start = time.perf_counter()
    shots = photograph_large_sample(
        out / "truth.zarr",
        out / "shots",
        PAIRS,
        camera_size=camera_size,
        seed=7,
        holder=holder,
        offset_deg=offset_deg,
        light_offset_deg=light_offset_deg,
        distance_factor=distance_factor,
        progress=False,
    )
    print(f"simulated {len(shots)} photos in {time.perf_counter() - start:.1f} s")
    grid = TexelGrid(size, size, pitch)
    errors = {}
    for correction in ("none", "first-order"):
        start = time.perf_counter()
        r = rectify_photos(
            [s["path"] for s in shots],
            [(s["nominal_view"], s["nominal_light"]) for s in shots],
            load_calibration(out / "calibration.json"),
            out / "sample.btf",
            out / correction,
            grid=grid,
            board=holder,
            light_positions=[FLASH if s["flash"] else s["light_pos_m"] for s in shots],
            sample_at=(at, at),
            correction=correction,
            max_deviation_deg=max_deviation_deg,
            progress=False,
        )
        print(
            f"rectify ({correction}): {len(shots)} photos of {camera_size[0]}x{camera_size[1]} px onto "
            f"{size}x{size} texels in {time.perf_counter() - start:.2f} s (in-call {r['seconds']:.2f} s)"
        )
        cset = read_constraint_set(out / correction)
        errors[correction] = [_error(c.image, c.mask, truth.image(v, l)) for c, (v, l) in zip(cset.constraints, PAIRS)]
    model = SampleBTFModel(CompressedBTF(out / "sample.btf"))
    points = grid.points(1)
    plain = read_constraint_set(out / "none").constraints
    for name, shot, facts, c, (v, l), e0, e1 in zip(
        NAMES, shots, r["photos"], plain, PAIRS, errors["none"], errors["first-order"]
    ):
        views, lights = _actual(shot, points)
        actual = photo_texture(truth, views, lights)
        perfect = actual * (
            model.mean_at(np.array(shot["nominal_view"]), np.array(shot["nominal_light"]))
            / model.mean_at(views, lights)
        )
        estimated = PinholeCamera(
            camera_size, cal.camera_matrix, cal.distortion, facts["camera_rotation"], facts["camera_translation_m"]
        )

        seen = shot["camera"].plane_points(estimated.project(points.reshape(-1, 3)))
        registration = np.sqrt(np.mean(np.sum((seen - points.reshape(-1, 3))[:, :2] ** 2, axis=1))) / (pitch / 1e3)
        print(
            f"{name:20s} view off {facts['view_deviation_deg'][1]:.1f} deg max, light off "
            f"{facts['light_deviation_deg'][1]:.1f}, valid {facts['valid_fraction']:.2f}: relative RMSE "
            f"{e0:.4f} without, {e1:.4f} with correction; floor {_error(c.image, c.mask, actual):.4f}, "
            f"correction limit {_error(perfect, c.mask, truth.image(v, l)):.4f}; "
            f"registration {registration:.3f} texel RMS"
        )
    print(f"mean: {np.mean(errors['none']):.4f} without, {np.mean(errors['first-order']):.4f} with")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--camera", default="640x480")
    p.add_argument("--offset-deg", type=float, default=3.0)
    p.add_argument("--light-offset-deg", type=float, default=None, help="default: --offset-deg")
    p.add_argument("--max-deviation-deg", type=float, default=15.0)
    p.add_argument("--boards", type=int, default=12)
    p.add_argument(
        "--distance-factor",
        type=float,
        default=DISTANCE_FACTOR,
        help=f"camera and light distance in board sides (default {DISTANCE_FACTOR})",
    )
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    run(
        a.size,
        tuple(int(v) for v in a.camera.split("x")),
        a.out,
        a.offset_deg,
        a.light_offset_deg,
        a.max_deviation_deg,
        a.boards,
        a.distance_factor,
    )
