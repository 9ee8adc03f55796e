"""btfdome photograph: the simulated outside camera's constraint and board photos, as a command."""

import json

import numpy as np

from acquisition.measurement import Measurement
from acquisition.raw import check_raw
from pipeline.cli import main
from tests.cli_helpers import assert_one_line_error, run_json


def test_photograph_writes_photos_boards_the_sample_truth_and_what_rectify_needs(tmp_path, capsys):
    large = tmp_path / "large.zarr"
    assert main(["material", "--family", "wood", "--size", "40x40", "--sampling", "dome1-13", "--out", str(large)]) == 0
    capsys.readouterr()
    out = tmp_path / "outside"
    args = ["photograph", large, "--board-photos", "2", "--camera-size", "320x240", "--sample-truth", "8,12,16,16"]
    r = run_json(capsys, *args, "--out", out)
    assert len(r["photos"]) == len(r["nominal"]) == len(r["light_positions"]) == 10
    assert len(r["calibration_photos"]) == 2 and r["sample_at"] == [8, 12]
    for path in r["photos"] + r["calibration_photos"]:
        assert path.startswith(str(out))
        check_raw(path)  # raises on a file LibRaw cannot decode
    assert json.loads((out / "outside.json").read_text()) == r
    info = run_json(capsys, "info", out)
    assert (info["kind"], info["photos"], info["board_photos"], info["sample_at"]) == (
        "outside photographs",
        10,
        2,
        [8, 12],
    )
    truth, crop = Measurement(large), Measurement(out / "sample-truth.zarr")
    np.testing.assert_array_equal(np.asarray(crop.radiance[:]), np.asarray(truth.radiance[:, :, 12:28, 8:24]))
    assert_one_line_error(
        capsys, *args, "--out", out, match="already exists; choose another output or pass --overwrite"
    )
    again = run_json(capsys, *args[:-2], "--board-photos", "3", "--out", out, "--overwrite")  # the advice works
    assert len(again["calibration_photos"]) == 3 and not (out / "sample-truth.zarr").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    assert_one_line_error(capsys, *args, "--out", tmp_path / "mine", "--overwrite", match="btfdome did not write")
    assert_one_line_error(
        capsys, "photograph", large, "--sample-truth", "30,30,16,16", "--out", tmp_path / "o2", match="region"
    )
    assert not (tmp_path / "o2").exists()


def test_a_camera_too_small_for_a_dng_is_reported_as_written_wxh(tmp_path, capsys):
    large = tmp_path / "large.zarr"
    assert main(["material", "--family", "wood", "--size", "16x16", "--sampling", "dome1-13", "--out", str(large)]) == 0
    capsys.readouterr()
    args = ("photograph", large, "--kind", "top", "--board-photos", "1", "--out", tmp_path / "o")
    assert_one_line_error(capsys, *args, "--camera-size", "30x10", match="at least 22 pixels, got 30x10")
    assert not (tmp_path / "o").exists()
