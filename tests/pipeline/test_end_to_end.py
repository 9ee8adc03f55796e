"""End to end at tiny size: the demo on the simulated dome, killed and resumed, and its report's numbers."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from acquisition.measurement import Measurement
from pipeline.cli import main
from synthesis.btf import CompressedBTF
from synthesis.evaluate import abrdf_rmse

#: The report's numbers are the stage outputs' (recomputed here) to this relative tolerance.
NUMBER_RTOL = 1e-6
KILL_AFTER_SHOTS = 40
WAIT_S = 300


def _demo(out, *extra):
    return [sys.executable, "-m", "pipeline.cli", "demo", "--out", str(out), "--size", "tiny", *extra]


def _journal_lines(out):
    journal = out / "run" / "session" / "journal.jsonl"
    return journal.read_text().count("\n") if journal.exists() else 0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A tiny demo killed (SIGKILL) during capture, then resumed to the end in this process."""
    out = tmp_path_factory.mktemp("e2e") / "demo"
    child = subprocess.Popen(_demo(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and child.poll() is None and _journal_lines(out) < KILL_AFTER_SHOTS:
        time.sleep(0.05)
    assert child.poll() is None, child.stderr.read().decode()
    child.send_signal(signal.SIGKILL)
    child.wait()
    child.stderr.close()
    shots_before = _journal_lines(out)
    assert KILL_AFTER_SHOTS <= shots_before < 169
    assert main(["demo", "--out", str(out), "--size", "tiny", "--json"]) == 0
    return out, shots_before


def test_killed_capture_resumes_without_losing_or_repeating_shots(demo):
    out, shots_before = demo
    entries = [json.loads(l) for l in (out / "run" / "session" / "journal.jsonl").read_text().splitlines()]
    keys = {(e["view"], e["light"], e["bracket"]) for e in entries}
    assert len(entries) == len(keys) == 169
    run = json.loads((out / "run" / "run.json").read_text())
    assert run["stages"]["capture"]["result"]["skipped"] == shots_before


def test_report_numbers_are_the_stage_outputs(demo):
    out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    truth = Measurement(out / "setup" / "truth.zarr")
    full = abrdf_rmse(CompressedBTF(out / "run" / "result.btf"), truth, progress=False)["abrdf_rmse"]
    e_ref = abrdf_rmse(CompressedBTF(out / "setup" / "truth.btf"), truth, progress=False)["abrdf_rmse"]
    assert summary["errors"]["full"]["abrdf_rmse"] == pytest.approx(full, rel=NUMBER_RTOL)
    assert summary["E_ref"] == pytest.approx(e_ref, rel=NUMBER_RTOL)
    gnn = abrdf_rmse(CompressedBTF(out / "run" / "guided-nn.btf"), truth, progress=False)["abrdf_rmse"]
    assert summary["errors"]["guided-nn"]["abrdf_rmse"] == pytest.approx(gnn, rel=NUMBER_RTOL)
    html = (out / "report.html").read_text()
    rows = dict(re.findall(r"<tr><td>([^<]+)</td><td>([0-9.]+)</td>", html))
    assert float(rows["full"]) == pytest.approx(full, abs=5e-6)
    assert float(rows["guided-nn"]) == pytest.approx(gnn, abs=5e-6)
    assert float(rows["E_ref (compressed truth)"]) == pytest.approx(e_ref, abs=5e-6)
    for name in ("report-renders.png", "report-constraints.png", "report-cylinders.png"):
        assert (out / name).stat().st_size > 1000
    # the renders, the constraint photos beside the result, the cylinders, the two calibrations' residuals
    assert html.count("data:image/jpeg;base64,") == 3 and html.count("data:image/png;base64,") == 2
    assert 'href="viewer/index.html?' in html
    site = json.loads((out / "viewer" / "btfdome-site.json").read_text())
    assert [b["name"] for b in site["btfs"]] == ["result.btf", "truth.btf"]
    stages = json.loads((out / "run" / "run.json").read_text())["stages"]
    for name in ("capture", "calibrate-dome", "assemble", "compress", "rectify", "enlarge"):
        assert f"<td>{name}</td><td>{stages[name]['seconds']:.1f}</td>" in html


def _linked_files(html):
    """The files report.html links (its embedded pictures' files among them), relative to it."""
    return [h for h in re.findall(r'<a href="([^"?]+)"', html) if "://" not in h]


def test_run_writes_its_report_and_prints_the_figures(demo, tmp_path, capsys):
    """`btfdome run` on the demo's (simulated) session: a copy of its run folder, evaluate redone."""
    out, _ = demo
    run = tmp_path / "run"
    shutil.copytree(out / "run", run, symlinks=True, copy_function=os.link, ignore=shutil.ignore_patterns("drop"))
    for name in ("report.html", "report-renders.png"):
        assert not (run / name).exists()
    state = json.loads((run / "run.json").read_text())
    (tmp_path / "run.toml").write_text(_toml(state["config"], {}))
    capsys.readouterr()
    assert main(["run", str(tmp_path / "run.toml"), "--out", str(run), "--force", "evaluate"]) == 0
    printed = capsys.readouterr()
    records = json.loads((run / "run.json").read_text())["stages"]
    estimate = records["enlarge"]["result"]["estimated_abrdf_rmse"]
    assert records["capture"] == state["stages"]["capture"]  # kept: the dome is not needed again
    html = (run / "report.html").read_text()
    assert f"<td>estimated error</td><td>ABRDF RMSE {estimate:.5f}" in html
    linked = _linked_files(html)
    assert {"report-renders.png", "report-constraints.png", "report-cylinders.png"} <= set(linked)
    for name in linked:
        assert (run / name).stat().st_size > 1000, name
    assert html.count("data:image/jpeg;base64,") == 3 and html.count("data:image/png;base64,") == 2
    lines = printed.out.splitlines()
    assert f"  estimated error: ABRDF RMSE {estimate:.5f}" in "\n".join(lines)
    assert f"  capture: {records['capture']['result']['shots']} shots, 0 reshoots" in printed.out
    assert any(line.startswith("  dome cameras: RMS ") for line in lines)
    assert any(line.startswith("  compression: k = 64") for line in lines)
    assert lines[-1] == f"report: {run / 'report.html'}"


def test_killed_synthesis_resumes_without_redoing_finished_stages(demo, capsys):
    out, _ = demo
    before = json.loads((out / "run" / "run.json").read_text())["stages"]
    child = subprocess.Popen(
        _demo(out, "--force", "enlarge"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    for line in child.stderr:
        # the baseline's stage starts a child interpreter (seconds of imports), so the kill lands inside it
        if line.startswith("[baseline]"):
            break
    child.send_signal(signal.SIGKILL)
    child.wait()
    child.stderr.close()
    middle = json.loads((out / "run" / "run.json").read_text())["stages"]
    assert "baseline" not in middle and "enlarge" in middle and "compress" in middle
    capsys.readouterr()
    assert main(["demo", "--out", str(out), "--size", "tiny"]) == 0
    err = capsys.readouterr().err
    for name in ("capture", "calibrate-dome", "assemble", "compress", "rectify", "enlarge"):
        assert f"[{name}] done earlier, kept" in err
    assert "[baseline] the guided-nn baseline" in err
    after = json.loads((out / "run" / "run.json").read_text())["stages"]
    assert after["compress"] == before["compress"]
    assert after["enlarge"] == middle["enlarge"]


def test_user_mistakes_are_one_line(tmp_path, capsys, demo):
    out, _ = demo
    config = tmp_path / "bad.toml"
    config.write_text('[dome]\nportt = "/dev/ttyUSB0"\n')
    assert main(["run", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown key 'portt'" in err
    config.write_text("[dome\n")
    assert main(["run", str(config)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "d"), "--family", "velvet"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    # A wrong port: the capture stage fails with one line, nothing earlier is touched.
    good = json.loads((out / "run" / "run.json").read_text())["config"]
    text = _toml(good, {"dome": {"port": str(tmp_path / "ttyUSB9")}})
    (tmp_path / "wrong-port.toml").write_text(text)
    assert main(["run", str(tmp_path / "wrong-port.toml"), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("btfdome run: error: cannot open port") and len([l for l in err if "error" in l]) == 1
    assert json.loads((tmp_path / "run" / "run.json").read_text())["stages"] == {}
    # A missing calibration target: refused before any stage runs.
    missing = {"constraints": {"calibration_photos": [str(tmp_path / "board99.dng")]}}
    (tmp_path / "missing.toml").write_text(_toml(good, missing))
    assert main(["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "run2")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "board99.dng does not exist" in err
    (tmp_path / "correction.toml").write_text(_toml(good, {"constraints": {"correction": "second-order"}}))
    assert main(["run", str(tmp_path / "correction.toml"), "--out", str(tmp_path / "run3")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "correction = 'second-order': choose one of" in err
    # Values a later stage would refuse are refused before the capture, not hours into the run.
    for n, (change, expected) in enumerate(
        [
            ({"synthesis": {"blend_noise": -1.0}}, "[synthesis]: --blend-noise must be 'auto' or in 0..100, got -1.0"),
            ({"synthesis": {"seed": -1}}, "[synthesis]: seed -1 must be 0 or more"),
            ({"synthesis": {"stages": "all"}}, "[synthesis]: unknown --stages 'all'"),
            ({"synthesis": {"components": 0}}, "[synthesis] components must be a positive number"),
            ({"flatfield": {"radiance": float("nan")}}, "[flatfield] radiance must be a positive number"),
            (
                {"constraints": {"nominal": ["abc"] * len(good["constraints"]["nominal"])}},
                "[constraints] nominal: 'abc' is not VIEW/LIGHT",
            ),
            ({"holder": {"marker_mm": 99.0}}, "[holder]: marker size 99.0 mm must be positive and smaller"),
            (
                {"constraints": {"sample_at": [9999, 0]}},
                "[sample] texels and [constraints] texels, sample_at: the sample",
            ),
        ]
    ):
        (tmp_path / f"late{n}.toml").write_text(_toml(good, change))
        assert main(["run", str(tmp_path / f"late{n}.toml"), "--out", str(tmp_path / f"late{n}")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and expected in err, err
        assert not (tmp_path / f"late{n}").exists()


def _toml(config, changes):
    """The demo's configuration as a TOML file, with `changes` ({section: {key: value}}) applied."""
    lines = []

    def value(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    for section, table in config.items():
        table = {**table, **changes.get(section, {})}
        lines.append(f"[{section}]")
        subtables = []
        for k, v in table.items():
            if isinstance(v, dict):
                subtables.append((k, v))
            elif v is not None:
                lines.append(f"{k} = {value(v)}")
        for k, sub in subtables:
            lines.append(f"[{section}.{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in sub.items() if vv is not None]
    return "\n".join(lines) + "\n"
