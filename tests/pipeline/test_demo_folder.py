"""What `btfdome demo --out DIR` refuses before any stage runs: a folder that holds something else. Every
stage is replaced by one that fails the test, so nothing here renders or captures."""

import pytest
import zarr

import pipeline.runner
from btfcore.errors import InputError
from pipeline.cli import main
from pipeline.demo import run_demo
from pipeline.runner import Runner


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
    Runner(tmp_path / "demo" / "setup", [], {"family": "wood", "size": "tiny", "seed": 1}, log=lambda line: None)
    with pytest.raises(_StageRan, match="_truth"):  # no truth on disk: the setup's first stage is done again
        run_demo(tmp_path / "demo", "wood", "tiny", 1)
