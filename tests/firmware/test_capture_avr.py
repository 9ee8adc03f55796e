"""`btfdome capture` against `btfdome simulate --firmware avr`: the ATmega2560 build in simavr behind
the port, the cameras triggered by its shutter lines, with line noise, missed triggers and a
controller reset; then a capture killed with SIGKILL and resumed, on the same running dome."""

import json
import signal
import subprocess
import sys
import time

import pytest

from pipeline.cli import main
from simulators.native import missing_build
from tests.acquisition.test_capture import N_SHOTS, _check_complete, _journal, capture_args

START_TIMEOUT_S = 120
FAULTS = "garble=0.03,miss=0.02,reset=5,seed=11"


@pytest.fixture
def avr_dome(tmp_path):
    """A running `btfdome simulate --firmware avr` (dome1-13, 16x16 texels); yields (port, drop, stats())."""
    reason = missing_build("avr")
    if reason:
        pytest.skip(reason)
    link, drop = tmp_path / "dome", tmp_path / "drop"
    child = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "simulate", "--link", str(link), "--drop-dir", str(drop)]
        + ["--texels", "16x16", "--camera-size", "160x120", "--firmware", "avr", "--faults", FAULTS, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    result = {}

    def stop():
        child.send_signal(signal.SIGTERM)
        out, err = child.communicate(timeout=START_TIMEOUT_S)
        assert child.returncode == 0, err
        result.update(json.loads(out))
        return result

    try:
        port = child.stdout.readline().strip()
        assert port == str(link), child.stderr.read()
        yield port, drop, stop
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def _capture_args(port, drop, session, *extra):
    return capture_args(port, drop, session, *extra, file_timeout=1, command_timeout=0.3)


def test_capture_with_faults_and_a_reset_then_sigkill_and_resume(avr_dome, tmp_path, capsys):
    port, drop, stop = avr_dome
    assert main(_capture_args(port, drop, tmp_path / "s1")) == 0
    result = json.loads(capsys.readouterr().out)
    _check_complete(tmp_path / "s1")
    assert result["shots"] == N_SHOTS and result["resets"] == 1 and result["retries"] > 0

    session = tmp_path / "s2"
    child = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", *_capture_args(port, drop, session)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and child.poll() is None:
        journal = session / "journal.jsonl"
        if journal.exists() and journal.read_text().count("\n") >= 60:
            break
        time.sleep(0.02)
    assert child.poll() is None, child.stderr.read().decode()
    child.send_signal(signal.SIGKILL)
    child.wait()
    child.stderr.close()
    done_before = len(_journal(session))
    assert 60 <= done_before < N_SHOTS
    assert main(_capture_args(port, drop, session, "--resume")) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["skipped"] == done_before and resumed["shots"] == N_SHOTS - done_before
    _check_complete(session)

    stats = stop()
    assert stats["light_errors"] == 0 and stats["timing_errors"] == 0, "LEDs and shutter times as commanded"
    assert stats["frames_garbled"] > 0 and stats["triggers_missed"] > 0
