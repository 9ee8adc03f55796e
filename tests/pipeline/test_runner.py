"""The resumable runner: finished stages are kept, and a damaged run record is refused in one line."""

import json

import pytest

from btfcore.errors import FormatError, InputError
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


def _dependent_stages(calls):
    """capture (keeps data, reads dome.sampling), rectify (reads constraints.nominal), enlarge (synthesis)."""

    def make(name, inputs, keeps_data=False):
        def run(runner):
            calls.append(name)
            runner.path(f"{name}.txt").write_text(name)
            return {}

        return Stage(name, run, (f"{name}.txt",), inputs=inputs, keeps_data=keeps_data)

    return [
        make("capture", ("dome.sampling",), keeps_data=True),
        make("rectify", ("constraints.nominal",)),
        make("enlarge", ("synthesis",)),
    ]


def _config(nominal="0,0/0,0", sampling="dome1-13", port="/dev/ttyUSB0", seed=0):
    return {
        "dome": {"sampling": sampling, "port": port},
        "constraints": {"nominal": [nominal]},
        "synthesis": {"seed": seed},
    }


def test_a_changed_value_redoes_only_the_stages_from_the_first_that_reads_it(tmp_path):
    calls, quiet = [], dict(log=lambda line: None)
    Runner(tmp_path / "r", _dependent_stages(calls), _config(), **quiet).run()
    assert calls == ["capture", "rectify", "enlarge"]
    Runner(tmp_path / "r", _dependent_stages(calls), _config(port="/dev/ttyUSB1"), **quiet).run()
    assert calls == ["capture", "rectify", "enlarge"]  # the port is no input of any stage
    Runner(tmp_path / "r", _dependent_stages(calls), _config(nominal="30,15/0,0"), **quiet).run()
    assert calls[3:] == ["rectify", "enlarge"]
    Runner(tmp_path / "r", _dependent_stages(calls), _config(nominal="30,15/0,0", seed=1), **quiet).run()
    assert calls[5:] == ["enlarge"]
    lines = []
    Runner(tmp_path / "r", _dependent_stages(calls), _config(nominal="30,15/0,0", seed=1), log=lines.append).run()
    assert calls[6:] == [] and lines == [f"[{s}] done earlier, kept" for s in ("capture", "rectify", "enlarge")]


def test_force_redoes_a_stage_after_its_value_was_corrected(tmp_path):
    calls, quiet = [], dict(log=lambda line: None)
    Runner(tmp_path / "r", _dependent_stages(calls), _config(), **quiet).run()
    Runner(tmp_path / "r", _dependent_stages(calls), _config(nominal="30,15/0,0"), force="rectify", **quiet).run()
    assert calls == ["capture", "rectify", "enlarge", "rectify", "enlarge"]


def test_a_changed_capture_plan_is_refused_and_the_session_kept(tmp_path):
    calls = []
    Runner(tmp_path / "r", _dependent_stages(calls), _config(), log=lambda line: None).run()
    with pytest.raises(InputError, match=r"dome.sampling changed since the capture stage ran"):
        Runner(tmp_path / "r", _dependent_stages(calls), _config(sampling="dome1"), log=lambda line: None)
    assert (tmp_path / "r" / "capture.txt").exists() and calls == ["capture", "rectify", "enlarge"]
