"""The resumable runner: finished stages are kept, a damaged run record is refused in one line, and a stage
in a child process of its own returns its memory, its errors and its Ctrl-C as one run in this process."""

import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from btfcore.errors import BtfdomeError, FormatError, InputError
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


#: What the stage in a child process allocates (MiB), and the share of it the parent may grow by meanwhile.
ALLOCATE_MB = 600
PARENT_GROWTH_SHARE = 0.25
#: How long the allocating stage holds its memory: several of PeakMemory's 50 ms samples.
HOLD_S = 0.5
#: Seconds a child process may take to start, end or clean up on a loaded machine.
CHILD_WAIT_S = 60


def _allocate(megabytes, context):
    """A stage (module level: it pickles) that fills `megabytes` MiB, holds them a moment and says where."""
    block = np.ones(megabytes * 2**20 // 8)
    time.sleep(HOLD_S)
    (context.path("allocated.txt")).write_text(str(block.nbytes))
    return {"pid": os.getpid()}


def _parent_rss_peak(stop, peak):
    me = psutil.Process()
    while not stop.is_set():
        peak[0] = max(peak[0], me.memory_info().rss)
        time.sleep(0.01)


def test_a_stage_in_its_own_process_returns_its_memory_and_its_peak_is_recorded(tmp_path):
    stage = Stage("big", functools.partial(_allocate, ALLOCATE_MB), ("allocated.txt",), own_process=True)
    before = psutil.Process().memory_info().rss
    stop, peak = threading.Event(), [before]
    sampler = threading.Thread(target=_parent_rss_peak, args=(stop, peak))
    sampler.start()
    try:
        record = Runner(tmp_path / "r", [stage], {"a": 1}, log=lambda line: None).run()["big"]
    finally:
        stop.set()
        sampler.join()
    assert record["result"]["pid"] != os.getpid()
    assert (tmp_path / "r" / "allocated.txt").read_text() == str(ALLOCATE_MB * 2**20)
    assert peak[0] - before < PARENT_GROWTH_SHARE * ALLOCATE_MB * 2**20  # the parent stayed small
    assert record["peak_rss_mb"] >= ALLOCATE_MB  # the process tree's peak covers the child
    assert record["cpu_seconds"] > 0  # the child's CPU time counts


class _Unpicklable(Exception):
    def __init__(self, a, b):
        super().__init__(f"{a} and {b}")


#: Exceptions a stage raises in its child process, by name (made there: one of them does not pickle).
_RAISED = {
    "input": lambda: InputError("the holder has no markers; put the board back"),
    "file": lambda: FileNotFoundError(2, "No such file or directory", "/nowhere/sample.zarr"),
    "bug": lambda: ValueError("a bug"),
    "unpicklable": lambda: _Unpicklable("one", "two"),
}


def _fail(name, context):
    raise _RAISED[name]()


def _first(context):
    context.path("first.txt").write_text("first")
    return {}


@pytest.mark.parametrize(
    "name, expected",
    [("input", InputError), ("file", FileNotFoundError), ("bug", ValueError), ("unpicklable", RuntimeError)],
)
def test_an_error_in_the_child_process_comes_back_as_raised(tmp_path, name, expected):
    stages = [
        Stage("first", _first, ("first.txt",)),
        Stage("second", functools.partial(_fail, name), own_process=True),
    ]
    with pytest.raises(expected) as caught:
        Runner(tmp_path / "r", stages, {"a": 1}, log=lambda line: None).run()
    raised = _RAISED[name]()
    assert str(raised) in str(caught.value)
    if isinstance(raised, OSError):
        assert caught.value.filename == raised.filename  # the command line names the file
    if expected in (ValueError, RuntimeError):  # a bug: where it happened in the child is told
        assert "in the child process" in caught.value.__notes__[0] and "_fail" in caught.value.__notes__[0]
    record = json.loads((tmp_path / "r" / "run.json").read_text())["stages"]
    assert list(record) == ["first"] and (tmp_path / "r" / "first.txt").exists()


def _kill_self(context):
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_child_process_killed_is_one_line(tmp_path):
    with pytest.raises(BtfdomeError, match=r"_kill_self: its process was killed by SIGKILL without an answer"):
        Runner(tmp_path / "r", [Stage("k", _kill_self, own_process=True)], {}, log=lambda line: None).run()


def _wait_for_interrupt(context):
    """Says it started (and its pid), then waits; Ctrl-C makes it clean up, slowly, and say so."""
    context.path("pid").write_text(str(os.getpid()))
    try:
        time.sleep(CHILD_WAIT_S)
    except KeyboardInterrupt:
        time.sleep(HOLD_S)  # a second SIGINT here would cut the cleanup short
        with open(context.path("cleaned"), "a") as f:
            f.write("cleaned\n")
        raise
    return {}


#: A run of one waiting stage in a child process, as `btfdome run` runs it (SIGTERM is Ctrl-C there too).
_SCRIPT = """
import signal, sys
from pathlib import Path
from pipeline.runner import Runner, Stage
from tests.pipeline.test_runner import _wait_for_interrupt

def terminate(signum, frame):
    raise KeyboardInterrupt

signal.signal(signal.SIGTERM, terminate)
try:
    Runner(Path(sys.argv[1]), [Stage("wait", _wait_for_interrupt, own_process=True)], {}).run()
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
"""


def _start_run(folder):
    """The script in a session of its own (its process group stands for a terminal's)."""
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    run = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT, str(folder)],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + CHILD_WAIT_S
    while not (folder / "pid").exists():
        assert time.monotonic() < deadline and run.poll() is None, run.communicate()
        time.sleep(0.05)
    time.sleep(0.2)  # the pid is written: the stage waits inside its try
    return run, int((folder / "pid").read_text())


def _gone(pid):
    deadline = time.monotonic() + CHILD_WAIT_S
    while psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_reaches_the_stage_once_and_the_run_says_interrupted(tmp_path, how):
    run, child = _start_run(tmp_path / "r")
    if how == "ctrl-c":
        os.killpg(run.pid, signal.SIGINT)  # as a terminal does: to every process of its group
    else:
        run.send_signal(signal.SIGTERM)
    out, err = run.communicate(timeout=CHILD_WAIT_S)
    assert run.returncode == 130 and out == "interrupted\n", err
    assert (tmp_path / "r" / "cleaned").read_text() == "cleaned\n"  # cleaned up once, not cut short
    assert _gone(child)
    assert json.loads((tmp_path / "r" / "run.json").read_text())["stages"] == {}


def test_a_killed_run_leaves_no_child_process_behind(tmp_path):
    run, child = _start_run(tmp_path / "r")
    run.kill()
    run.communicate()
    assert _gone(child)
