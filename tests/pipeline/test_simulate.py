"""`btfdome simulate` as users run it: a separate process on a pseudo-terminal, stopped by a signal."""

import json
import signal
import subprocess
import sys
import time

from acquisition.cameras import HotFolderCamera, camera_folder
from acquisition.controller import DomeController
from pipeline.cli import main

START_TIMEOUT_S = 60


def test_simulate_serves_a_port_until_stopped(tmp_path):
    link = tmp_path / "dome"
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pipeline.cli",
            "simulate",
            "--link",
            str(link),
            "--drop-dir",
            str(tmp_path / "drop"),
            "--texels",
            "16x16",
            "--camera-size",
            "160x120",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = child.stdout.readline().strip()
        assert port == str(link), child.stderr.read()
        with DomeController(port) as c:
            assert c.info.layout == "dome1-13" and c.info.n_cameras == 13
            camera = HotFolderCamera(2, camera_folder(tmp_path / "drop", 2))
            c.expose(5, 1000, 2)
            assert camera.collect(time.monotonic() + 30).suffix == ".dng"
        child.send_signal(signal.SIGTERM)
        out, err = child.communicate(timeout=START_TIMEOUT_S)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    stats = json.loads(out)
    assert stats["exposes"] == 1 and stats["files_written"] == 1
    assert not link.exists()


def test_bad_fault_spec_is_one_line(tmp_path, capsys):
    assert main(["simulate", "--link", str(tmp_path / "d"), "--drop-dir", str(tmp_path), "--faults", "sparks=3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "sparks=3" in err and len(err.splitlines()) == 1
    assert main(["simulate", "--link", str(tmp_path / "d"), "--drop-dir", str(tmp_path), "--faults", "miss=2"]) == 2


def test_an_unbuilt_firmware_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("simulators.native.BUILD", tmp_path / "no-build")
    code = main(["simulate", "--link", str(tmp_path / "d"), "--drop-dir", str(tmp_path), "--firmware", "avr"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "make firmware" in err
