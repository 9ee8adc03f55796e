"""The resumable runner: finished stages are kept, and a damaged run record is refused in one line."""

import json

import pytest

from btfcore.errors import FormatError
from pipeline.runner import Runner, Stage


def _stages(calls):
    def make(name):
        def run(runner):
            calls.append(name)
            runner.path(f"{name}.txt").write_text(name)
            return {"name": name}

        return Stage(name, run, (f"{name}.txt",))

    return [make("first"), make("second")]


def test_a_second_run_keeps_finished_stages(tmp_path):
    calls = []
    Runner(tmp_path / "r", _stages(calls), {"a": 1}, log=lambda line: None).run()
    Runner(tmp_path / "r", _stages(calls), {"a": 1}, log=lambda line: None).run()
    assert calls == ["first", "second"]
    (tmp_path / "r" / "second.txt").unlink()
    records = Runner(tmp_path / "r", _stages(calls), {"a": 1}, log=lambda line: None).run()
    assert calls == ["first", "second", "second"] and records["second"]["result"] == {"name": "second"}


@pytest.mark.parametrize(
    "damage",
    [
        lambda state: [],
        lambda state: {**state, "stages": "x"},
        lambda state: {**state, "stages": {"first": "x"}},
        lambda state: {k: v for k, v in state.items() if k != "stages"},
        lambda state: {k: v for k, v in state.items() if k != "config"},
        lambda state: {**state, "format_version": "1"},
    ],
)
def test_a_damaged_run_record_is_refused(tmp_path, damage):
    Runner(tmp_path / "r", _stages([]), {"a": 1}, log=lambda line: None).run()
    record = tmp_path / "r" / "run.json"
    record.write_text(json.dumps(damage(json.loads(record.read_text()))))
    with pytest.raises(FormatError, match="run.json"):
        Runner(tmp_path / "r", _stages([]), {"a": 1}, log=lambda line: None)
