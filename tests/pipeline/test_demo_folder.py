"""What `btfdome demo --out DIR` refuses before any stage runs: a folder that holds something else, a demo
of another family, size or seed whose simulated dome has shot (its shots would be mixed with the new
truth), a demo whose setup is gone, and an unknown --force stage. Every stage is replaced by one that fails
the test, so nothing here renders or captures."""

import shutil

import pytest
import zarr

import pipeline.runner
from btfcore.errors import InputError
from pipeline.cli import main
from pipeline.demo import run_demo
from pipeline.runner import Runner
from tests.cli_helpers import assert_one_line_error


class _StageRan(Exception):
    pass


@pytest.fixture(autouse=True)
def no_stage_runs(monkeypatch):
    """Every demo stage runs in a child process: starting one raises `_StageRan` (with the stage's function)."""

    def ran(function, context):
        raise _StageRan(getattr(function, "func", function).__name__)

    monkeypatch.setattr(pipeline.runner, "run_in_child", ran)


def _tree(folder):
    """{relative path: bytes} of every file under `folder`."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _demo_with_shots(out, family="wood", size="tiny", seed=1):
    """A demo folder as a tiny demo leaves it, in what the check reads: the setup's run record and the
    sessions of the flat field and of the capture."""
    Runner(out / "setup", [], {"family": family, "size": size, "seed": seed}, log=lambda line: None)
    Runner(out / "run", [], {"dome": {"brackets": 1}}, log=lambda line: None)
    for session in ("setup/flat", "run/session"):
        (out / session).mkdir(parents=True)
        (out / session / "session.json").write_text("{}")
    return _tree(out)


def test_a_folder_that_holds_something_else_is_refused_in_one_line(tmp_path, capsys):
    store = tmp_path / "wood.zarr"
    zarr.open_group(str(store), mode="w").attrs["format"] = "btfdome.measurement"
    before = _tree(store)
    assert main(["demo", "--out", str(store), "--size", "tiny"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"--out {store} holds a btfdome measurement, not a demo; choose a new or empty folder" in err
    assert _tree(store) == before and sorted(p.name for p in store.iterdir()) == sorted(before)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("a")
    with pytest.raises(InputError, match=r"holds 1 entries \(a.txt\), not a demo"):
        run_demo(tmp_path / "notes", size="tiny")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file"):
        run_demo(tmp_path / "file", size="tiny")


def test_a_new_or_empty_folder_and_a_demo_of_the_same_values_are_run(tmp_path):
    (tmp_path / "empty").mkdir()
    for out in (tmp_path / "new", tmp_path / "empty"):
        with pytest.raises(_StageRan, match="_truth"):
            run_demo(out, size="tiny")
    _demo_with_shots(tmp_path / "demo")
    with pytest.raises(_StageRan, match="_truth"):  # no truth on disk: the setup's first stage is done again
        run_demo(tmp_path / "demo", "wood", "tiny", 1)


@pytest.mark.parametrize(
    "change, expected",
    [
        (
            {"family": "leather"},
            "holds the demo of --family wood with the shots of its simulated dome; "
            "--family leather needs new shots: choose another --out",
        ),
        ({"size": "small"}, "holds the demo of --size tiny with the shots of its simulated dome; --size small"),
        ({"seed": 2, "family": "carpet"}, "holds the demo of --family wood --seed 1 with"),
    ],
    ids=["family", "size", "seed-and-family"],
)
def test_another_material_on_a_demo_that_has_shot_is_refused_before_any_stage(tmp_path, change, expected):
    out = tmp_path / "demo"
    before = _demo_with_shots(out)
    with pytest.raises(InputError, match=expected.replace("(", r"\(")) as refused:
        run_demo(out, **{"family": "wood", "size": "tiny", "seed": 1, **change})
    assert "\n" not in str(refused.value)
    assert _tree(out) == before  # nothing replaced, not even the setup's record


def test_another_material_before_the_dome_has_shot_redoes_the_setup(tmp_path):
    out = tmp_path / "demo"
    Runner(out / "setup", [], {"family": "wood", "size": "tiny", "seed": 1}, log=lambda line: None)
    with pytest.raises(_StageRan, match="_truth"):
        run_demo(out, "leather", "tiny", 1)


def test_an_unknown_force_stage_is_refused_in_one_line_before_the_setup_runs(tmp_path, capsys):
    out = tmp_path / "demo"
    stages = "capture, calibrate-dome, assemble, compress, calibrate-photos, rectify, enlarge, evaluate, baseline, "
    assert_one_line_error(
        capsys,
        *("demo", "--out", out, "--size", "tiny", "--force", "enlarj"),
        match=f"--force enlarj: no such stage; the stages are {stages}scores, report",
    )
    assert not out.exists()  # no setup stage ran, not even its run record was written
    for stage in ("capture", "evaluate", "report"):  # the run's and the demo's own stages pass the check
        with pytest.raises(_StageRan, match="_truth"):
            run_demo(out, size="tiny", force=stage)


@pytest.mark.parametrize(
    "damage, missing",
    [
        ("setup", "whose setup/ is missing"),
        ("setup/run.json", "whose setup/run.json is missing"),
    ],
)
def test_a_demo_that_lost_its_setup_is_refused_saying_what_is_missing(tmp_path, capsys, damage, missing):
    out = tmp_path / "demo"
    _demo_with_shots(out)
    (out / "report.html").write_text("<html></html>")
    if (out / damage).is_dir():
        shutil.rmtree(out / damage)
    else:
        (out / damage).unlink()
    before = _tree(out)
    assert_one_line_error(
        capsys,
        *("demo", "--out", out, "--size", "tiny"),
        match=f"--out {out} holds a demo (run/, report.html) {missing}: it recorded the --family, --size and "
        f"--seed of the material its shots show; put it back, choose another --out, or remove {out} to start over",
    )
    assert _tree(out) == before
