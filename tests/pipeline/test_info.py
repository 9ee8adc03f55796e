"""btfdome info on every kind of thing btfdome writes (issue 15, point 7)."""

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
    update_calibration(tmp_path / "cal.json", "color", {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]})
    assert run_json(capsys, "info", tmp_path / "cal.json")["sections"] == ["color"]


def test_info_on_something_else_is_one_line(tmp_path, capsys):
    (tmp_path / "x.json").write_text("{}")
    assert_one_line_error(capsys, "info", tmp_path / "x.json", match="is not a btfdome calibration file")
    (tmp_path / "folder").mkdir()
    assert_one_line_error(capsys, "info", tmp_path / "folder", match="neither a btfdome measurement")
    assert_one_line_error(capsys, "info", tmp_path / "nothing", match="no such file or folder")
