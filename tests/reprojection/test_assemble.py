"""A capture session of the simulated dome, calibrated from its own markers, assembles into the truth."""

import numpy as np
import pytest

from acquisition.measurement import Measurement
from acquisition.raw import decode_linear
from acquisition.session import CaptureSession
from btfcore.directions import sampling
from calibration import geometric
from calibration.calibfile import load_calibration, update_calibration
from pipeline.cli import main
from simulators.dome import RenderedShots, SimulatedDome
from simulators.materials import render_measurement

#: Relative RMSE per image against the truth: shot noise, demosaicing, and camera pixels that straddle
#: texel edges (measured: mean 1.7%, worst 2.4% at 640x480, about 9 pixels across a texel).
MEAN_RELATIVE_RMSE = 0.025
MAX_RELATIVE_RMSE = 0.04
#: Overall scale recovered by the flat field.
SCALE_RTOL = 0.02
CAMERA_SIZE = (640, 480)
FLAT_RADIANCE = 0.5


def _capture(source, tmp_path, name, plan):
    with SimulatedDome(source, tmp_path / f"drop-{name}") as dome:
        code = main(
            [
                "capture",
                "--port",
                dome.port,
                "--drop-dir",
                str(tmp_path / f"drop-{name}"),
                "--plan",
                plan,
                "--sampling",
                "dome1-13",
                "--session",
                str(tmp_path / name),
                "--exposure-us",
                "20000",
                "--file-timeout",
                "10",
            ]
        )
    assert code == 0
    return tmp_path / name


@pytest.fixture(scope="module")
def dome_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("assemble")
    dirs = sampling("dome1-13").directions
    render_measurement("leather", (24, 24), dirs, dirs, tmp / "truth.zarr", seed=2, progress=False)
    source = RenderedShots(tmp / "truth.zarr", camera_size=CAMERA_SIZE)
    session = _capture(source, tmp, "s", "measurement")
    flat = _capture(
        RenderedShots(tmp / "truth.zarr", camera_size=CAMERA_SIZE, flat_radiance=FLAT_RADIANCE),
        tmp,
        "flat",
        "flatfield",
    )
    h = source.holder
    spec = geometric.board_spec("charuco", h.squares, h.square_mm, h.marker_mm, h.dictionary)
    s = CaptureSession.resume(session, lock=False)
    images = {v: decode_linear(session / s.entries[(v, 0, 0)]["file"]).rgb[..., ::-1] for v in range(13)}
    cal = geometric.calibrate_camera(
        [geometric.detect_board(images[v], spec) for v in range(13)], [f"cam{v:03d}" for v in range(13)]
    )
    path = tmp / "calibration.json"
    intr = cal.intrinsics
    update_calibration(
        path,
        "camera",
        {
            "image_size": list(CAMERA_SIZE),
            "camera_matrix": intr.camera_matrix.tolist(),
            "distortion": intr.distortion.ravel().tolist(),
        },
    )
    extrinsics = {}
    for v in range(13):
        R, t, _ = geometric.board_pose(images[v], spec, intr)
        extrinsics[f"cam{v:03d}"] = {"R": R.tolist(), "t": t.tolist()}
    update_calibration(path, "extrinsics", extrinsics)
    return tmp, session, flat, path, h


def _assemble_args(tmp, session, flat, calibration, holder, out):
    return [
        "assemble",
        str(session),
        "--calibration",
        str(calibration),
        "--flat-session",
        str(flat),
        "--flat-radiance",
        str(FLAT_RADIANCE),
        "--texels",
        "24x24",
        "--pitch-mm",
        str(Measurement(tmp / "truth.zarr").texel_pitch_mm),
        "--squares",
        f"{holder.squares[0]}x{holder.squares[1]}",
        "--square-mm",
        str(holder.square_mm),
        "--out",
        str(out),
    ]


def test_assembled_measurement_matches_the_truth(dome_run):
    tmp, session, flat, calibration, holder = dome_run
    assert main(_assemble_args(tmp, session, flat, calibration, holder, tmp / "m.zarr")) == 0
    truth, got = Measurement(tmp / "truth.zarr"), Measurement(tmp / "m.zarr")
    assert got.radiance.shape == truth.radiance.shape and got.color_space == "camera-rgb"
    errors, ratios = [], []
    inner = (slice(1, -1), slice(1, -1))  # edge texels mix with the board around the sample
    for v in range(13):
        for li in range(13):
            x, y = got.image(v, li)[inner], truth.image(v, li)[inner]
            errors.append(np.sqrt(np.mean((x - y) ** 2)) / y.mean())
            ratios.append(x.mean() / y.mean())
    assert np.mean(errors) < MEAN_RELATIVE_RMSE and np.max(errors) < MAX_RELATIVE_RMSE
    assert abs(np.median(ratios) - 1) < SCALE_RTOL


def test_assemble_refuses_missing_poses_and_incomplete_sessions(dome_run, tmp_path, capsys):
    tmp, session, flat, calibration, holder = dome_run
    bare = tmp_path / "bare.json"
    update_calibration(bare, "camera", load_calibration(calibration).document["camera"])
    assert main(_assemble_args(tmp, session, flat, bare, holder, tmp_path / "m.zarr")) == 2
    assert "no pose for camera cam000" in capsys.readouterr().err
    assert main(_assemble_args(tmp, flat, session, calibration, holder, tmp_path / "m.zarr")) == 2
    assert "flatfield plan where a measurement session is needed" in capsys.readouterr().err
    assert not (tmp_path / "m.zarr").exists()


def test_assembly_on_a_local_cluster_equals_local_threads(dome_run, tmp_path):
    from distributed import LocalCluster

    tmp, session, flat, calibration, holder = dome_run
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        args = _assemble_args(tmp, session, flat, calibration, holder, tmp_path / "cluster.zarr")
        assert main(args + ["--scheduler", cluster.scheduler_address]) == 0
    assert main(_assemble_args(tmp, session, flat, calibration, holder, tmp_path / "local.zarr")) == 0
    a, b = Measurement(tmp_path / "cluster.zarr"), Measurement(tmp_path / "local.zarr")
    np.testing.assert_array_equal(np.asarray(a.radiance[:]), np.asarray(b.radiance[:]))


def test_a_wrong_board_size_is_refused_by_pose_and_by_assemble(dome_run, tmp_path, capsys):
    tmp, session, flat, _, holder = dome_run
    s = CaptureSession.resume(session, lock=False)
    files = [str(session / s.entries[(v, 0, 0)]["file"]) for v in range(13)]
    names = [f"cam{v:03d}" for v in range(13)]
    board = ["--squares", f"{holder.squares[0]}x{holder.squares[1]}", "--marker-mm", str(holder.marker_mm)]
    cal = tmp_path / "cal.json"
    assert main(["calibrate", "camera", *files, *board, "--square-mm", str(holder.square_mm), "--out", str(cal)]) == 0
    wrong = 5 / 3 * holder.square_mm  # the operator's 5 mm for a 3 mm board
    pose = ["calibrate", "pose", *files, "--names", *names, *board, "--distance-mm", "650", "--out", str(cal)]
    capsys.readouterr()
    assert main([*pose, "--square-mm", str(wrong)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "check the board's --square-mm" in err, err
    assert "extrinsics" not in load_calibration(cal).document  # nothing was written
    assert main([*pose, "--square-mm", str(holder.square_mm)]) == 0
    args = _assemble_args(tmp, session, flat, cal, holder, tmp_path / "m.zarr")
    args[args.index("--square-mm") + 1] = str(wrong)
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "was calibrated with" in err and "give the same --square-mm" in err
    assert not (tmp_path / "m.zarr").exists()
