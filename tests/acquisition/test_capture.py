"""Capture sessions on the simulated dome over a real pseudo-terminal: faults, kills, resumes."""

import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections import Counter

import pytest

from acquisition.raw import check_raw
from acquisition.session import sha256_file
from pipeline.cli import main
from simulators.dome import DomeFaults, RecordedShots, RenderedShots, SimulatedDome

N_SHOTS = 169  # dome1-13: 13 cameras x 13 lights
#: Generous for a loaded 2-core machine; a missed trigger costs this long.
FILE_TIMEOUT_S = "2"
COMMAND_TIMEOUT_S = "0.2"
#: The tests with missed triggers and a reset: each miss costs one file timeout and a reset up to
#: `LATE_WAIT_TIMEOUTS` of them (36 s of the fault test at 2 s), and a file that still comes later only adds a
#: reshoot, which those tests allow. Not 1 s: with four busy processes beside it on 2 cores the fault test
#: then gave up ("no camera delivered any file in 4 passes"; 2026-12-17, reproduced), at 2 s it passed.
FAULT_FILE_TIMEOUT_S = "2"
#: Passes those tests allow (the default is 4): under load a camera whose file comes after the timeout sits
#: out the pass, and at 2 s with a benchmark beside the suite cam009 did so in 4 passes in a row ("delivered
#: no usable file in 4 passes", 2026-12-17). Alone, the fault test needs 2; more passes cost nothing then.
FAULT_OPTIONS = ("--file-timeout", FAULT_FILE_TIMEOUT_S, "--max-attempts", "8")


@pytest.fixture(scope="module")
def source(wood_small_dome13):
    return RenderedShots(wood_small_dome13, camera_size=(160, 120))


@pytest.fixture(scope="module")
def wood_small_dome13(tmp_path_factory):
    from btfcore.directions import sampling
    from simulators.materials import render_measurement

    path = tmp_path_factory.mktemp("dome") / "wood.zarr"
    dirs = sampling("dome1-13").directions
    render_measurement("wood", (32, 32), dirs, dirs, path, seed=5, progress=False)
    return path


def capture_args(port, drop, session, *extra, file_timeout=FILE_TIMEOUT_S, command_timeout=COMMAND_TIMEOUT_S):
    """`btfdome capture` of the dome1-13 measurement plan at `port` (also the AVR firmware's tests)."""
    return [
        "capture",
        "--port",
        port,
        "--drop-dir",
        str(drop),
        "--plan",
        "measurement",
        "--sampling",
        "dome1-13",
        "--session",
        str(session),
        "--file-timeout",
        str(file_timeout),
        "--command-timeout",
        str(command_timeout),
        "--exposure-us",
        "2000",
        "--json",
        *extra,
    ]


def _args(dome, drop, session, *extra):
    return capture_args(dome.port, drop, session, *extra)


def _journal(session):
    return [json.loads(line) for line in (session / "journal.jsonl").read_text().splitlines()]


def _check_complete(session, n=N_SHOTS):
    entries = _journal(session)
    keys = Counter((e["view"], e["light"], e["bracket"]) for e in entries)
    assert len(keys) == n and set(keys.values()) == {1}, "every shot exactly once"
    for e in entries:
        path = session / e["file"]
        assert sha256_file(path) == e["sha256"]
        check_raw(path)
    assert sorted(p.name for p in (session / "raw").iterdir()) == sorted(os.path.basename(e["file"]) for e in entries)
    assert json.loads((session / "session.json").read_text())["status"] == "complete"
    return entries


def test_full_plan_with_faults_journals_every_shot_once(source, tmp_path, capsys):
    faults = DomeFaults(garble=0.05, miss=0.02, reset=6, truncate=(40,), seed=11)
    with SimulatedDome(source, tmp_path / "drop", faults) as dome:
        assert main(_args(dome, tmp_path / "drop", tmp_path / "s", *FAULT_OPTIONS)) == 0
        stats = dome.stats()
    result = json.loads(capsys.readouterr().out)
    _check_complete(tmp_path / "s")
    assert result["shots"] == N_SHOTS and result["complete"]
    assert stats["frames_garbled"] > 0 and result["retries"] > 0
    assert result["resets"] == 1 and stats["files_truncated"] == 1
    assert result["reshoots"] >= stats["triggers_missed"] + stats["files_truncated"]
    assert stats["camera_errors"] == []
    rejected = list((tmp_path / "s" / "rejected").glob("*IMG_*"))
    assert len(rejected) >= 1  # the truncated file is kept, not deleted


def test_two_captures_in_a_row_on_one_running_dome_both_fire_every_shot(source, tmp_path, capsys):
    """Each capture numbers its commands from 0; protocol 2 scopes the reply cache to one host session."""
    with SimulatedDome(source, tmp_path / "drop") as dome:
        for name in ("s1", "s2"):
            assert main(_args(dome, tmp_path / "drop", tmp_path / name)) == 0
            result = json.loads(capsys.readouterr().out)
            assert result["shots"] == N_SHOTS and result["reshoots"] == 0
            _check_complete(tmp_path / name)
        assert dome.stats()["fired"] == 2 * N_SHOTS // 13  # one EXPOSE ... ALL per light and capture


def test_a_capture_after_one_with_the_wrong_drop_folder_fires_every_shot(source, tmp_path, capsys):
    """Issue 15: the first capture watches an empty folder and gives up; the rerun used to be answered from the
    reply cache and fail ("delivered no usable file") every time."""
    (tmp_path / "wrong").mkdir()
    with SimulatedDome(source, tmp_path / "drop") as dome:
        args = _args(dome, tmp_path / "wrong", tmp_path / "s1", "--file-timeout", "0.3", "--max-attempts", "1")
        assert main(args) == 2
        capsys.readouterr()
        written = -1
        while written != dome.stats()["files_written"]:  # the cameras finish the first capture's shots
            written = dome.stats()["files_written"]
            time.sleep(1)
        assert main(_args(dome, tmp_path / "drop", tmp_path / "s2")) == 0
    assert json.loads(capsys.readouterr().out)["reshoots"] == 0
    _check_complete(tmp_path / "s2")


def test_sigkill_in_the_middle_then_resume(source, tmp_path, capsys):
    with SimulatedDome(source, tmp_path / "drop", DomeFaults(miss=0.02, seed=3)) as dome:
        session = tmp_path / "s"
        child = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", *_args(dome, tmp_path / "drop", session, *FAULT_OPTIONS)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 120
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
        assert main(_args(dome, tmp_path / "drop", session, "--resume", *FAULT_OPTIONS)) == 0
    result = json.loads(capsys.readouterr().out)
    entries = _check_complete(session)
    assert result["skipped"] == done_before and result["shots"] == N_SHOTS - done_before
    assert len(entries) == N_SHOTS


def test_resume_reshoots_missing_and_corrupt_files(source, tmp_path, capsys):
    with SimulatedDome(source, tmp_path / "drop") as dome:
        session = tmp_path / "s"
        assert main(_args(dome, tmp_path / "drop", session)) == 0
        entries = _journal(session)
        (session / entries[3]["file"]).unlink()
        with open(session / entries[10]["file"], "r+b") as f:
            f.truncate(1000)
        with open(session / "journal.jsonl", "a") as f:
            f.write('{"view": 0, "light"')  # a line torn by a crash
        capsys.readouterr()
        assert main(_args(dome, tmp_path / "drop", session, "--resume")) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["shots"] == 2 and result["skipped"] == N_SHOTS - 2
    _check_complete(session)


def test_recorded_session_drives_the_dome(source, tmp_path, capsys):
    with SimulatedDome(source, tmp_path / "drop1") as dome:
        assert main(_args(dome, tmp_path / "drop1", tmp_path / "first")) == 0
    recorded = {(e["view"], e["light"]): e["sha256"] for e in _journal(tmp_path / "first")}
    with SimulatedDome(RecordedShots(tmp_path / "first"), tmp_path / "drop2") as dome:
        assert main(_args(dome, tmp_path / "drop2", tmp_path / "second")) == 0
    replayed = {(e["view"], e["light"]): e["sha256"] for e in _check_complete(tmp_path / "second")}
    assert replayed == recorded


def test_dead_camera_stops_with_one_line_and_stays_resumable(source, tmp_path, capsys):
    session = tmp_path / "s"
    with SimulatedDome(source, tmp_path / "drop", DomeFaults(dead=(4,))) as dome:
        code = main(_args(dome, tmp_path / "drop", session, "--file-timeout", "0.3", "--max-attempts", "2"))
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "cam004" in err and "--resume" in err
    assert json.loads((session / "session.json").read_text())["status"] == "interrupted"
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_args(dome, tmp_path / "drop", session, "--resume")) == 0
    _check_complete(session)


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG instead of being killed
    resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))


def test_full_disk_is_one_line_and_resumable(source, tmp_path, capsys):
    session = tmp_path / "s"
    with SimulatedDome(source, tmp_path / "drop") as dome:
        child = subprocess.run(
            [sys.executable, "-m", "pipeline.cli", *_args(dome, tmp_path / "drop", session)],
            capture_output=True,
            text=True,
            preexec_fn=_limit_file_size,
            timeout=300,
        )
        assert child.returncode == 2, child.stderr
        line = child.stderr.strip()
        assert len(line.splitlines()) == 1 and "file size limit" in line and "--resume" in line
        complete_lines = (session / "journal.jsonl").read_text().count("\n")  # the last one may be torn
        assert 0 < complete_lines < N_SHOTS
        assert main(_args(dome, tmp_path / "drop", session, "--resume")) == 0
    _check_complete(session)


@pytest.mark.parametrize(
    "damage, message",
    [
        (
            lambda s: s.joinpath("journal.jsonl").write_text(
                json.dumps(
                    {
                        "view": 0,
                        "light": 0,
                        "bracket": 0,
                        "exposure_us": 2000,
                        "camera": "cam000",
                        "file": "../../etc/passwd",
                        "sha256": "0",
                        "time": "",
                    }
                )
                + "\n"
            ),
            "outside the session",
        ),
        (lambda s: s.joinpath("session.json").write_text("{}"), "not a btfdome capture session"),
    ],
)
def test_damaged_sessions_are_refused(source, tmp_path, capsys, damage, message):
    session = tmp_path / "s"
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_args(dome, tmp_path / "drop", session, "--max-attempts", "1")) == 0
        damage(session)
        capsys.readouterr()
        assert main(_args(dome, tmp_path / "drop", session, "--resume")) == 2
    assert message in capsys.readouterr().err


def test_session_of_another_plan_and_existing_folder(source, tmp_path, capsys):
    session = tmp_path / "s"
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_args(dome, tmp_path / "drop", session)) == 0
        capsys.readouterr()
        assert main(_args(dome, tmp_path / "drop", session, "--resume", "--brackets", "3")) == 2
        assert "holds another plan" in capsys.readouterr().err
        assert main(_args(dome, tmp_path / "drop", session)) == 2
        assert "pass --resume" in capsys.readouterr().err
        # 100 brackets of one stop around 2 ms: the shortest would round to 0 us, refused before the session
        assert main(_args(dome, tmp_path / "drop", tmp_path / "s100", "--brackets", "100")) == 2
        assert "makes the shortest exposure" in capsys.readouterr().err and not (tmp_path / "s100").exists()


def test_unknown_port_is_exit_2(tmp_path, capsys):
    code = main(
        [
            "capture",
            "--port",
            str(tmp_path / "ttyUSB7"),
            "--drop-dir",
            str(tmp_path),
            "--plan",
            "measurement",
            "--session",
            str(tmp_path / "s"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "cannot open port" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_a_wrong_drop_folder_is_named_and_never_created(source, tmp_path, capsys):
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_args(dome, tmp_path / "dorp", tmp_path / "s1")) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--drop-dir" in err and "dorp does not exist" in err
        assert not (tmp_path / "dorp").exists() and not (tmp_path / "s1").exists()
        (tmp_path / "elsewhere").mkdir()  # exists, but no camera writes there
        args = _args(dome, tmp_path / "elsewhere", tmp_path / "s2", "--file-timeout", "0.2", "--max-attempts", "1")
        assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no camera delivered any file" in err and "elsewhere" in err, err


def test_ctrl_c_of_a_capture_says_the_session_keeps_its_shots(source, tmp_path, capsys, monkeypatch):
    from acquisition import capture_stage

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(capture_stage, "run_plan", interrupted)
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_args(dome, tmp_path / "drop", tmp_path / "s")) == 130
    err = capsys.readouterr().err.strip()
    assert err == (
        "btfdome capture: interrupted; the session keeps every verified shot; run the same command with "
        "--resume to go on"
    )
    assert json.loads((tmp_path / "s" / "session.json").read_text())["status"] == "interrupted"


def _constraint_args(dome, drop, session, *extra):
    args = _args(dome, drop, session, "--pairs", "0,0/30,75", *extra)
    args[args.index("measurement")] = "constraints"
    return args


def test_lights_from_a_relight_lp_file_maps_plan_lights_to_the_file_order(source, tmp_path, capsys):
    from btfcore.directions import sampling, to_theta_phi
    from calibration.light_files import write_lp

    dirs = sampling("dome1-13").directions
    reverse = dirs[::-1]
    write_lp(tmp_path / "dome.lp", reverse, [f"l{i:02d}.jpg" for i in range(len(dirs))])
    with SimulatedDome(source, tmp_path / "drop") as dome:
        assert main(_constraint_args(dome, tmp_path / "drop", tmp_path / "a")) == 0
        assert (
            main(_constraint_args(dome, tmp_path / "drop", tmp_path / "b", "--lights-from", str(tmp_path / "dome.lp")))
            == 0
        )
        capsys.readouterr()
        write_lp(tmp_path / "short.lp", dirs[:5])
        code = main(
            _constraint_args(dome, tmp_path / "drop", tmp_path / "c", "--lights-from", str(tmp_path / "short.lp"))
        )
        assert code == 2 and "lists 5 lights, the dome has 13" in capsys.readouterr().err
    plan_a = json.loads((tmp_path / "a" / "session.json").read_text())["plan"]
    plan_b = json.loads((tmp_path / "b" / "session.json").read_text())["plan"]
    (light_a,), (light_b,) = plan_a["lights"], plan_b["lights"]
    assert light_b == len(dirs) - 1 - light_a
    theta, phi = to_theta_phi(reverse[light_b])
    assert (round(float(theta)), round(float(phi))) == (30, 75)


#: A slow camera link (each file written this long after its trigger reached the camera) and one file later still:
#: the second file of the capture (light 1) comes `LATE_S + LAG_S` after its trigger, past `LATE_FILE_TIMEOUT_S`.
LAG_S, LATE_S, LATE_FILE_TIMEOUT_S = 0.4, 1.3, "1"


def test_a_late_file_is_set_aside_and_never_taken_for_another_shot(source, tmp_path, capsys):
    """One camera lit by every light (13 triggers). Its file of light 1 comes after the file timeout, so the shot is
    given up; the late file must go to `late/`, and every journalled file must be the one the camera took for that
    shot (the files of the slow camera otherwise shift by one from the third light on: the bug seen under load)."""
    faults = DomeFaults(lag=LAG_S, late=(2,), late_s=LATE_S)
    with SimulatedDome(source, tmp_path / "drop", faults) as dome:
        args = _args(
            dome, tmp_path / "drop", tmp_path / "s", "--mean-view", "0,0", "--file-timeout", LATE_FILE_TIMEOUT_S
        )
        args[args.index("measurement")] = "constraints"
        assert main(args) == 0
    result = json.loads(capsys.readouterr().out)
    written = {sha: (camera, light, name) for camera, light, _us, name, sha in dome.rig.written}
    plan = json.loads((tmp_path / "s" / "session.json").read_text())["plan"]
    entries = _check_complete(tmp_path / "s", n=13)
    taken = {(e["view"], e["light"]): written[e["sha256"]][:2] for e in entries}
    assert taken == {(e["view"], e["light"]): (plan["cameras"][e["view"]], plan["lights"][e["light"]]) for e in entries}
    late_name = dome.rig.written[1][3]
    assert [p.name.endswith(late_name) for p in (tmp_path / "s" / "late").glob("*IMG_*")] == [True]
    # the camera sat out the rest of the first pass: lights 1 to 12 were taken in the second
    assert result["late_files"] == 1 and result["reshoots"] == 12 and result["passes"] == 2


def test_a_second_file_of_a_trigger_fired_again_after_a_reset_is_set_aside(source, tmp_path, capsys):
    """Two cameras under one light, one EXPOSE each: the dome reboots at the second, after the first camera
    fired, so the trigger is fired again and that camera delivers two files. The first is the shot's (same
    camera, light and exposure either way); the second must land in `late/`, not in the hot folder for the next
    capture to trip over, nor in another shot."""
    faults = DomeFaults(reset=2, lag=0.1)
    with SimulatedDome(source, tmp_path / "drop", faults) as dome:
        args = _args(dome, tmp_path / "drop", tmp_path / "s", "--pairs", "0,0/30,75", "30,15/30,75")
        args[args.index("measurement")] = "constraints"
        assert main(args + ["--file-timeout", LATE_FILE_TIMEOUT_S]) == 0
    result = json.loads(capsys.readouterr().out)
    written = {sha: (camera, light) for camera, light, _us, _name, sha in dome.rig.written}
    plan = json.loads((tmp_path / "s" / "session.json").read_text())["plan"]
    entries = _check_complete(tmp_path / "s", n=2)
    assert {written[e["sha256"]] for e in entries} == {(plan["cameras"][e["view"]], plan["lights"][0]) for e in entries}
    first = min(plan["cameras"])  # one EXPOSE per camera in index order: this one fired before the reboot
    second = [name for camera, _l, _us, name, _sha in dome.rig.written if camera == first][1]
    assert any(p.name.endswith(second) for p in (tmp_path / "s" / "late").glob("*IMG_*"))
    assert not any(p.is_file() for p in (tmp_path / "drop").rglob("*"))
    # every owed file came late or never: one extra per camera after the reboot, one per shot given up (the
    # other camera's extra never comes: the reboot was before its EXPOSE ran)
    assert result["resets"] == 1 and result["late_files"] + result["missed_triggers"] == 2 + result["reshoots"]
