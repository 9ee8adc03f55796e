"""btfdome info on every kind of thing btfdome writes (issue 15, point 7)."""

import json
import shutil

import pytest

from acquisition.plan import measurement_plan
from acquisition.session import CaptureSession
from btfcore.directions import sampling
from calibration.calibfile import update_calibration
from pipeline.cli import main
from pipeline.runner import Runner, Stage
from tests.cli_helpers import assert_one_line_error, run_json


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    d = tmp_path_factory.mktemp("info")
    args = ["material", "--family", "wood", "--size", "24x16", "--sampling", "dome1-13", "--out", str(d / "m.zarr")]
    assert main(args) == 0
    assert main(["constraints", str(d / "m.zarr"), "--kind", "random10", "--out", str(d / "c")]) == 0
    return d


def test_info_on_a_measurement_and_a_constraint_set(material, capsys):
    m = run_json(capsys, "info", material / "m.zarr")
    assert m["kind"] == "measurement" and m["size"] == [24, 16] and m["views"] == 13
    c = run_json(capsys, "info", material / "c")
    assert c["kind"] == "constraint set" and c["size"] == [24, 16] and c["constraints"] == 10
    assert c["kinds"] == {"direction": 10}


def test_info_on_a_session_counts_verified_shots(tmp_path, capsys):
    dirs = sampling("dome1-13").directions
    with CaptureSession.create(tmp_path / "s", measurement_plan("dome1-13", dirs, dirs), {"dome_id": "t"}):
        pass
    r = run_json(capsys, "info", tmp_path / "s")
    assert r["kind"] == "capture session" and r["status"] == "interrupted"
    assert (r["shots_planned"], r["shots_verified"], r["sampling"]) == (169, 0, "dome1-13")


def test_info_on_a_run_folder_and_a_calibration(tmp_path, capsys):
    stage = Stage("only", lambda runner: {"x": 1}, ())
    Runner(tmp_path / "r", [stage], {"a": 1}, log=lambda line: None).run()
    r = run_json(capsys, "info", tmp_path / "r")
    assert r["kind"] == "run" and r["stages"]["only"]["status"] == "done"
    assert run_json(capsys, "info", tmp_path / "r" / "run.json") == r  # the record names its folder
    update_calibration(tmp_path / "cal.json", "color", {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]})
    assert run_json(capsys, "info", tmp_path / "cal.json")["sections"] == ["color"]


def test_info_on_something_else_is_one_line(tmp_path, capsys):
    (tmp_path / "x.json").write_text("{}")
    assert_one_line_error(capsys, "info", tmp_path / "x.json", match="is not a btfdome calibration file")
    (tmp_path / "folder").mkdir()
    assert_one_line_error(capsys, "info", tmp_path / "folder", match="neither a btfdome measurement")
    assert_one_line_error(capsys, "info", tmp_path / "nothing", match="no such file or folder")
    (tmp_path / "photo.dng").write_bytes(b"II*\x00")
    assert_one_line_error(capsys, "info", tmp_path / "photo.dng", match="is a file of no kind btfdome info describes")


def test_info_on_a_viewer_site_names_its_btfs_and_how_to_serve_it(material, tmp_path, capsys):
    run_json(capsys, "compress", material / "m.zarr", "--components", "4", "--out", tmp_path / "m.btf")
    run_json(capsys, "view", tmp_path / "m.btf", "--export", tmp_path / "site")
    r = run_json(capsys, "info", tmp_path / "site")
    assert r["kind"] == "viewer site" and r["btfs"] == ["m.btf"] and r["files"] > 3
    assert main(["info", str(tmp_path / "site")]) == 0
    assert f"serve it with btfdome view {tmp_path / 'site'}" in capsys.readouterr().out


def test_info_on_a_demo_folder_names_its_material_and_errors(tmp_path, capsys):
    Runner(tmp_path / "d" / "run", [Stage("only", lambda runner: {}, ())], {}, log=lambda line: None).run()
    errors = {"to": {"abrdf_rmse": 0.02, "blur": 0.1}, "full": {"abrdf_rmse": 0.012, "blur": 0.03}}
    summary = {"family": "wood", "size": "tiny", "E_ref": 0.004, "errors": errors}
    (tmp_path / "d" / "summary.json").write_text(json.dumps(summary))
    r = run_json(capsys, "info", tmp_path / "d")
    assert (r["kind"], r["family"], r["demo_size"], r["errors"]) == ("demo", "wood", "tiny", errors)
    assert main(["info", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "demo folder (wood, size tiny)" in out and "full       ABRDF RMSE 0.01200 (3.00 x E_ref)" in out, out


def test_info_on_an_exported_ubo2014_file_and_a_store_with_a_missing_chunk(material, tmp_path, capsys):
    b = tmp_path / "m.btf"
    assert main(["compress", str(material / "m.zarr"), "--components", "4", "--out", str(b)]) == 0
    assert main(["export", str(b), "--out", str(tmp_path / "u.btf")]) == 0
    capsys.readouterr()
    u = run_json(capsys, "info", tmp_path / "u.btf")
    assert (u["kind"], u["size"], u["views"], u["lights"], u["color_model"]) == ("UBO2014 file", [24, 16], 13, 13, 11)
    assert run_json(capsys, "info", b)["damaged"] is None
    shutil.rmtree(b / "U" / "c")  # zarr would read the missing chunk as zeros
    damaged = run_json(capsys, "info", b)
    assert damaged["kind"] == "compressed BTF" and "1 of 1 chunks of 'U' are missing" in damaged["damaged"]
