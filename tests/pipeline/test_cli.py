"""The command line: results as JSON, and exit code 2 with one line for every user mistake."""

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import psutil
import pytest
import zarr

from acquisition.measurement import Measurement
from btfcore.directions import to_theta_phi
from btfcore.images import read_exr, write_exr
from pipeline.cli import EXIT_BROKEN_PIPE, main
from pipeline.commands import enlarge as enlarge_command
from tests.cli_helpers import assert_one_line_error, run, run_json


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    assert (
        main(
            [
                "material",
                "--family",
                "leather",
                "--size",
                "40x32",
                "--sampling",
                "dome1-13",
                "--seed",
                "2",
                "--out",
                str(d / "m.zarr"),
            ]
        )
        == 0
    )
    assert main(["compress", str(d / "m.zarr"), "--components", "16", "--out", str(d / "m.btf")]) == 0
    return d


def test_material_compress_evaluate_render_info(tmp_path, capsys, stores):
    made = run_json(
        capsys,
        "material",
        "--family",
        "wood",
        "--size",
        "24x16",
        "--sampling",
        "dome1-13",
        "--out",
        tmp_path / "w.zarr",
    )
    assert made["size"] == [24, 16] and made["views"] == 13
    c = run_json(
        capsys,
        "compress",
        tmp_path / "w.zarr",
        "--components",
        "8",
        "--region",
        "4,2,16,12",
        "--out",
        tmp_path / "w.btf",
    )
    assert c["components"] == 8 and len(c["singular_values"]) == 8
    e = run_json(capsys, "evaluate", tmp_path / "w.btf", "--reference", tmp_path / "w.zarr")
    assert e["texels"] == 16 * 12 and 0 < e["abrdf_rmse"] < e["reference_rms"]
    e2 = run_json(capsys, "evaluate", stores / "m.btf", "--reference", stores / "m.zarr", "--region", "0,0,10,10")
    assert e2["texels"] == 100
    r = run_json(capsys, "render", stores / "m.btf", "--view", "0,0", "--light", "75,30", "--out", tmp_path / "a.png")
    assert r["size"] == [40, 32] and (tmp_path / "a.png").stat().st_size > 0
    run_json(capsys, "render", stores / "m.zarr", "--view", "20,10", "--light", "40,200", "--out", tmp_path / "a.exr")
    info = run_json(capsys, "info", stores / "m.btf")
    assert info["kind"] == "compressed BTF" and info["components"] == 16
    code, out, _ = run(capsys, "info", stores / "m.zarr")
    assert code == 0 and "measurement, 40x32 texels, 13 views x 13 lights" in out


def test_import_command(tmp_path, capsys, rng):
    folder = tmp_path / "scan"
    folder.mkdir()
    dirs = [[0, 0, 1], [0.6, 0, 0.8]]
    (folder / "directions.json").write_text(json.dumps({"views": dirs, "lights": dirs}))
    for v in range(2):
        for l in range(2):
            write_exr(folder / f"v{v:03d}_l{l:03d}.exr", rng.random((6, 9, 3), dtype=np.float32))
    r = run_json(capsys, "import", folder, "--out", tmp_path / "m.zarr")
    assert r == {"out": str(tmp_path / "m.zarr"), "views": 2, "lights": 2, "size": [9, 6]}
    # options of a UBO2014 re-fit are refused for a folder, not ignored (a newcomer's trial)
    for option in (["--components", "8"], ["--seed", "0"], ["--seed", "1", "--scheduler", "x"]):
        match = "apply only" if len(option) > 2 else "applies only to a UBO2014 file's re-fit"
        assert_one_line_error(capsys, "import", folder, *option, "--out", tmp_path / "o.zarr", match=match)
    # a bad direction is named in directions.json, not in the store it would have gone to
    (folder / "directions.json").write_text(json.dumps({"views": dirs, "lights": [[0, 0, 1], [0.6, 0, -0.8]]}))
    match = "scan/directions.json: lights[1] points below the surface"
    assert_one_line_error(capsys, "import", folder, "--out", tmp_path / "o.zarr", match=match)
    (folder / "directions.json").write_text(json.dumps({"views": dirs, "lights": dirs}))
    (folder / "v001_l001.exr").unlink()
    assert_one_line_error(capsys, "import", folder, "--out", tmp_path / "n.zarr", match="missing")
    assert not (tmp_path / "n.zarr").exists()


def test_bad_input_exits_2_with_one_line(tmp_path, capsys, stores):
    m, b = stores / "m.zarr", stores / "m.btf"
    assert_one_line_error(capsys, "compress", tmp_path / "absent.zarr", "--out", tmp_path / "x", match="no such file")
    (tmp_path / "plain").mkdir()
    assert_one_line_error(
        capsys, "compress", tmp_path / "plain", "--out", tmp_path / "x", match="not a btfdome measurement"
    )
    assert_one_line_error(capsys, "compress", m, "--region", "30,30,20,20", "--out", tmp_path / "x", match="outside")
    assert_one_line_error(capsys, "compress", m, "--out", b, match="already exists")
    assert_one_line_error(capsys, "evaluate", b, "--reference", m, "--region", "0,0,99,1", match="outside")
    assert_one_line_error(
        capsys, "material", "--family", "marble", "--size", "8x8", "--out", tmp_path / "x", match="invalid choice"
    )
    assert_one_line_error(
        capsys, "material", "--family", "wood", "--size", "big", "--out", tmp_path / "x", match="WIDTHxHEIGHT"
    )
    assert_one_line_error(
        capsys,
        "material",
        "--family",
        "wood",
        "--size",
        "8x8",
        "--sampling",
        "dome9",
        "--out",
        tmp_path / "x",
        match="unknown sampling",
    )
    assert_one_line_error(
        capsys, "render", b, "--view", "0,0", "--light", "30", "--out", tmp_path / "x.png", match="THETA,PHI"
    )
    assert_one_line_error(
        capsys, "render", b, "--view", "0,0", "--light", "30,0", "--out", tmp_path / "x.jpg", match="unknown image type"
    )
    assert_one_line_error(capsys, "compress", m, "--out", tmp_path / "no" / "dir" / "x.btf", match="does not exist")
    # argparse takes a value that begins with '-' for an option: the line says how to write it
    assert_one_line_error(
        capsys, "render", b, "--view", "-10,0", "--light", "30,0", "--out", tmp_path / "x.png",
        match="a value that begins with '-' is written --view=VALUE",
    )  # fmt: skip
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_unknown_version_and_nan_radiance_exit_2(tmp_path, capsys, stores):
    import shutil

    copy = tmp_path / "m.zarr"
    shutil.copytree(stores / "m.zarr", copy)
    g = zarr.open_group(str(copy), mode="r+")
    g["radiance"][3, 4, 5, 6, 0] = np.nan
    assert_one_line_error(capsys, "compress", copy, "--out", tmp_path / "x.btf", match="NaN")
    assert_one_line_error(
        capsys,
        "evaluate",
        stores / "m.btf",
        "--reference",
        copy,
        match="m.zarr holds NaN or infinite radiance at texels",
    )
    m = Measurement(copy)
    view, light = (",".join(f"{float(a):.6f}" for a in to_theta_phi(d)) for d in (m.view_dirs[3], m.light_dirs[4]))
    assert_one_line_error(
        capsys,
        "render",
        copy,
        "--view",
        view,
        "--light",
        light,
        "--out",
        tmp_path / "r.exr",
        match="holds NaN or infinite radiance",
    )
    g["radiance"][3, 4, 5, 6, 0] = -1.0
    assert_one_line_error(capsys, "compress", copy, "--out", tmp_path / "x.btf", match="negative")
    g.attrs["format_version"] = 7
    assert_one_line_error(capsys, "info", copy, match="newer than this btfdome reads")
    assert not (tmp_path / "x.btf").exists()


def test_mismatched_directions_exit_2(tmp_path, capsys, stores):
    # 8x8 texels: the directions are compared before the sizes, so a smaller store gives the same refusal
    assert (
        main(
            [
                "material",
                "--family",
                "leather",
                "--size",
                "8x8",
                "--sampling",
                "dome1-25",
                "--out",
                str(tmp_path / "m25.zarr"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert_one_line_error(
        capsys,
        "evaluate",
        stores / "m.btf",
        "--reference",
        tmp_path / "m25.zarr",
        match="13 view directions but m25.zarr has 25",
    )


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_an_interrupted_command_leaves_no_output(tmp_path, capsys, monkeypatch, how):
    from simulators import materials

    calls = {"n": 0}
    original = materials.MaterialRenderer.image

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 40:
            if how == "ctrl-c":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)  # as a scheduler or `kill` ends a job
        return original(self, *a, **k)

    monkeypatch.setattr(materials.MaterialRenderer, "image", interrupted)
    code, _, err = run(capsys, "material", "--family", "wood", "--size", "16x16", "--out", tmp_path / "w.zarr")
    assert code == 130 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL or how == "ctrl-c", "the handler is put back"


def test_damaged_stores_unwritable_outputs_and_memory_exit_2(tmp_path, capsys, stores, monkeypatch):
    damaged = tmp_path / "damaged.zarr"
    shutil.copytree(stores / "m.zarr", damaged)
    chunk = next(p for p in sorted((damaged / "radiance" / "c").rglob("*")) if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[:10])
    assert_one_line_error(
        capsys,
        "compress",
        damaged,
        "--components",
        "4",
        "--out",
        tmp_path / "x.btf",
        match=f"{damaged}/radiance could not be read, it is damaged or incomplete",
    )
    chunk.unlink()  # zarr would read a missing chunk as zeros
    assert_one_line_error(
        capsys,
        "render",
        damaged,
        "--view",
        "0,0",
        "--light",
        "0,0",
        "--out",
        tmp_path / "r.exr",
        match="1 of 169 chunks of 'radiance' are missing",
    )
    btf = tmp_path / "damaged.btf"
    shutil.copytree(stores / "m.btf", btf)
    attrs = json.loads((btf / "zarr.json").read_text())
    attrs["attributes"]["eps"] = "x"
    (btf / "zarr.json").write_text(json.dumps(attrs))
    assert_one_line_error(capsys, "info", btf, match="no valid 'eps' attribute (a positive number), found 'x'")
    (damaged / "radiance" / "zarr.json").write_text("garbage")
    assert_one_line_error(capsys, "info", damaged, match="damaged or incomplete (JSONDecodeError")
    truncated = tmp_path / "truncated.btf"  # of two inputs, the message names the damaged one
    shutil.copytree(stores / "m.btf", truncated)
    chunk = next(p for p in sorted((truncated / "SV" / "c").rglob("*")) if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[:10])
    assert_one_line_error(
        capsys,
        "evaluate",
        stores / "m.btf",
        "--reference",
        truncated,
        match=f"{truncated}/SV could not be read, it is damaged or incomplete",
    )
    material = ("material", "--family", "wood", "--size", "8x8")
    assert_one_line_error(
        capsys,
        *material,
        "--out",
        "/proc/btfdome-test",
        match="cannot write /proc/btfdome-test (No such file or directory): choose an --out in a folder you can",
    )
    assert_one_line_error(
        capsys, *material, "--seed=-1", "--out", tmp_path / "x.zarr", match="seed -1 must be 0 or more"
    )

    def out_of_memory(*a, **k):
        raise MemoryError

    monkeypatch.setattr("pipeline.commands.material.render_measurement", out_of_memory)
    assert_one_line_error(
        capsys, "material", "--family", "wood", "--size", "8x8", "--out", tmp_path / "x.zarr", match="not enough memory"
    )
    assert not (tmp_path / "x.btf").exists() and not (tmp_path / "x.zarr").exists()


def test_an_unwritable_output_is_named_as_the_user_gave_it_with_what_to_do(tmp_path, capsys, stores, monkeypatch):
    from btfcore.storage import temporary_sibling

    m, b = stores / "m.zarr", stores / "m.btf"
    advice = "choose an --out in a folder you can write to"
    for argv, out in (
        (("material", "--family", "wood", "--size", "8x8"), "/proc/x.zarr"),
        (("compress", m, "--components", "2"), "/proc/x.btf"),
        (("render", b), "/proc/x.png"),
        (("export", b), "/proc/e.btf"),
    ):
        assert_one_line_error(
            capsys, *argv, "--out", out, match=f"cannot write {out} (No such file or directory): {advice}"
        )
    assert_one_line_error(capsys, "view", b, "--export", "/proc/site", match="cannot write /proc/site (No such file")
    (tmp_path / "somefile.txt").write_text("")
    assert_one_line_error(
        capsys, "export", b, "--out", tmp_path / "somefile.txt" / "e.btf", match="is a file, not a folder"
    )
    code, _, err = run(capsys, "export", b, "--out", "/proc/e.btf")
    assert code == 2 and "partial" not in err, err  # never the temporary it writes first

    out = tmp_path / "ro" / "x.zarr"
    out.parent.mkdir()
    for number, match in (
        (errno.EROFS, f"cannot write {out} (Read-only file system): {advice}"),
        (errno.EACCES, f"cannot write {out} (Permission denied): {advice}"),
        (errno.ENOSPC, f"cannot write {out} (No space left on device): free some space or choose an --out on another"),
    ):

        def refused(*a, number=number, **k):  # the file system's refusal as a write inside the temporary raises it
            raise OSError(number, os.strerror(number), str(temporary_sibling(out) / "radiance" / "zarr.json"))

        monkeypatch.setattr("pipeline.commands.material.render_measurement", refused)
        assert_one_line_error(capsys, "material", "--family", "wood", "--size", "8x8", "--out", out, match=match)

    def full(*a, **k):  # a flush (fsync) names no file
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("pipeline.commands.material.render_measurement", full)
    material = ("material", "--family", "wood", "--size", "8x8")
    assert_one_line_error(capsys, *material, "--out", out, match=f"cannot write {out} (No space left")


def test_temporaries_of_killed_processes_are_removed(tmp_path, capsys):
    from btfcore import storage

    dead = next(pid for pid in range(2**22 - 1, 2**21, -1) if not psutil.pid_exists(pid))
    owners = (
        ("w.zarr", storage._HOST, dead),
        ("w.zarr", storage._HOST, os.getpid()),
        ("w.zarr", "elsewhere", dead),
        ("v.zarr", storage._HOST, dead),
    )
    stale, alive, other_host, other_output = (
        tmp_path / f".{name}.partial-{host}-{pid}-0123abcd" for name, host, pid in owners
    )
    for folder in (stale, alive, other_host, other_output):
        folder.mkdir()
    run_json(
        capsys, "material", "--family", "wood", "--size", "8x8", "--sampling", "dome1-13", "--out", tmp_path / "w.zarr"
    )
    assert not stale.exists() and alive.exists() and other_host.exists() and other_output.exists()


def test_overwrite_replaces_only_earlier_outputs(tmp_path, capsys, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    material = ("material", "--family", "wood", "--size", "8x8", "--sampling", "dome1-13")
    assert_one_line_error(capsys, *material, "--out", mine, "--overwrite", match="a folder that btfdome did not write")
    assert (mine / "notes.txt").read_text() == "keep me"
    monkeypatch.chdir(mine)
    for out in (".", "..", mine):
        assert_one_line_error(capsys, *material, "--out", out, "--overwrite", match="the current folder or one above")
    assert (mine / "notes.txt").read_text() == "keep me"
    run_json(capsys, *material, "--out", tmp_path / "w.zarr")
    run_json(capsys, *material, "--seed", "2", "--out", tmp_path / "w.zarr", "--overwrite")
    (tmp_path / "empty").mkdir()
    run_json(capsys, *material, "--out", tmp_path / "empty", "--overwrite")


def test_overwrite_never_replaces_an_input(tmp_path, capsys):
    material = ("material", "--family", "wood", "--size", "8x8", "--sampling", "dome1-13")
    m, b = tmp_path / "m.zarr", tmp_path / "m.btf"
    run_json(capsys, *material, "--out", m)
    run_json(capsys, "compress", m, "--components", "4", "--out", b)
    (tmp_path / "link.zarr").symlink_to(m)
    for source, out in ((m, m), (tmp_path / "link.zarr", m), (m, tmp_path / "link.zarr"), (m / "radiance", m)):
        assert_one_line_error(capsys, "compress", source, "--out", out, "--overwrite", match="is also the input")
    assert_one_line_error(capsys, "export", b, "--out", b, "--overwrite", match="is also the input btf")
    for out in (m / "x.btf", m / "radiance" / "y.btf"):  # nor writes inside one, with --overwrite or without
        assert_one_line_error(capsys, "compress", m, "--out", out, match="lies inside the input measurement")
    assert_one_line_error(capsys, "export", b, "--out", b / "e.btf", match="lies inside the input btf")
    assert not (m / "x.btf").exists() and not (b / "e.btf").exists()
    assert run_json(capsys, "info", m)["kind"] == "measurement"
    assert run_json(capsys, "info", b)["kind"] == "compressed BTF"
    run_json(capsys, "compress", m, "--components", "4", "--out", b, "--overwrite")  # an earlier output: replaced


def test_a_reader_that_closes_standard_output_ends_the_command_without_a_traceback(stores):
    """`btfdome info X | true`: the summary meets a closed pipe (a newcomer's trial saw BrokenPipeError's
    traceback and exit 1); the command ends with the shell's SIGPIPE status and nothing on stderr."""
    read, write = os.pipe()
    os.close(read)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "pipeline.cli", "info", str(stores / "m.btf")],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            cwd=Path(__file__).parents[2],
        )
    finally:
        os.close(write)
    assert (done.returncode, done.stderr) == (EXIT_BROKEN_PIPE, "")


def test_a_damaged_chunk_is_one_line_however_many_reads_were_in_flight(tmp_path, capsys):
    """zarr reads a store's chunks as concurrent asyncio tasks: a damaged one left its siblings pending,
    and the process printed hundreds of lines of them at exit after the one-line error (a newcomer's
    trial; 0 to 550 lines from run to run, so three runs)."""
    store = tmp_path / "m.zarr"
    run_json(capsys, "material", "--family", "wood", "--size", "64x64", "--sampling", "dome1-13", "--out", store)
    chunk = sorted(p for p in (store / "radiance").rglob("*") if p.is_file() and p.name != "zarr.json")[4]
    chunk.write_bytes(chunk.read_bytes()[:100])
    for _ in range(3):
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipeline.cli",
                "compress",
                str(store),
                "--components",
                "8",
                "--out",
                str(tmp_path / "t.btf"),
            ],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parents[2],
        )
        assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr[:2000]
        assert "m.zarr/radiance could not be read, it is damaged or incomplete" in done.stderr


def test_no_command_and_help(capsys):
    assert main([]) == 2
    with pytest.raises(SystemExit) as e:
        main(["compress", "--help"])
    assert e.value.code == 0
    assert "examples:" in capsys.readouterr().out


def test_an_unknown_option_points_to_the_help_of_its_command(capsys, stores):
    match = "btfdome info: error: unrecognized arguments: --bogus (see btfdome info --help)"
    assert_one_line_error(capsys, "info", stores / "m.btf", "--bogus", match=match)
    assert_one_line_error(capsys, "--bogus", match="error: unrecognized arguments: --bogus (see btfdome --help)")


def test_the_files_the_help_texts_name_exist(monkeypatch):
    from pipeline.cli import build_parser

    monkeypatch.setenv("COLUMNS", "1000")  # no path wrapped at a hyphen
    root = Path(__file__).resolve().parents[2]
    commands = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name, parser in commands.items():
        for path in re.findall(r"\bdocs/[\w./-]*\w", parser.format_help()):
            assert (root / path).exists(), f"btfdome {name} --help names {path}, which does not exist"


def test_a_missing_constraint_set_is_no_such_file_as_a_missing_sample(tmp_path, capsys, stores):
    args = ("--size", "64x64", "--sample-at", "16,16", "--out", tmp_path / "w.btf")
    missing = tmp_path / "nonexist"
    assert_one_line_error(
        capsys, "enlarge", stores / "m.btf", missing, *args, match=f"{missing}: no such file or folder"
    )
    missing.mkdir()  # a folder that is there but holds no set keeps its own advice
    assert_one_line_error(
        capsys, "enlarge", stores / "m.btf", missing, *args, match="make one with btfdome constraints"
    )
    assert not (tmp_path / "w.btf").exists()


def test_constraints_and_enlarge_commands(tmp_path, capsys):
    assert (
        main(
            [
                "material",
                "--family",
                "carpet",
                "--size",
                "48x48",
                "--sampling",
                "dome1-13",
                "--out",
                str(tmp_path / "big.zarr"),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "compress",
                str(tmp_path / "big.zarr"),
                "--components",
                "32",
                "--region",
                "12,12,24,24",
                "--out",
                str(tmp_path / "s.btf"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    c = run_json(capsys, "constraints", tmp_path / "big.zarr", "--kind", "mean", "--out", tmp_path / "mean")
    assert c["size"] == [48, 48] and c["constraints"] == ["mean view 0.0,0.0"]
    r = run_json(
        capsys,
        "enlarge",
        tmp_path / "s.btf",
        tmp_path / "mean",
        "--size",
        "48x48",
        "--sample-at",
        "12,12",
        "--out",
        tmp_path / "r.btf",
    )
    assert r["seconds"] > 0 and r["peak_rss_mb"] > 0 and len(r["to_changes"]) == 3 + 2  # levels, refinements
    assert r["texels_outside_sample"] == 0 and r["warnings"] == []
    e = run_json(capsys, "evaluate", tmp_path / "r.btf", "--reference", tmp_path / "big.zarr")
    assert e["texels"] == 48 * 48
    assert_one_line_error(
        capsys,
        "enlarge",
        tmp_path / "s.btf",
        tmp_path / "mean",
        "--size",
        "48x48",
        "--sample-at",
        "40,0",
        "--out",
        tmp_path / "x.btf",
        match="does not fit",
    )
    assert_one_line_error(
        capsys,
        "enlarge",
        tmp_path / "s.btf",
        tmp_path / "mean",
        "--size",
        "64x64",
        "--sample-at",
        "0,0",
        "--out",
        tmp_path / "x.btf",
        match="on the output's grid",
    )
    assert_one_line_error(
        capsys,
        "constraints",
        tmp_path / "big.zarr",
        "--kind",
        "sideways",
        "--out",
        tmp_path / "x",
        match="invalid choice",
    )
    assert_one_line_error(
        capsys,
        "enlarge",
        tmp_path / "s.btf",
        tmp_path / "mean",
        "--size",
        "48x48",
        "--sample-at",
        "12,12",
        "--refine-patches",
        "4,x",
        "--out",
        tmp_path / "x.btf",
        match="expected sizes like 4,2",
    )
    assert_one_line_error(
        capsys,
        "enlarge",
        tmp_path / "s.btf",
        tmp_path / "mean",
        "--size",
        "48x48",
        "--sample-at",
        "12,12",
        "--refine-patches",
        "2,4",
        "--out",
        tmp_path / "x.btf",
        match="must be decreasing",
    )
    for option, value in (
        ("--alpha", "0"),
        ("--alpha", "inf"),
        ("--lambda", "inf"),
        ("--blend-noise", "1e200"),
        ("--beta", "nan"),
    ):
        assert_one_line_error(
            capsys,
            "enlarge",
            tmp_path / "s.btf",
            tmp_path / "mean",
            "--size",
            "48x48",
            "--sample-at",
            "12,12",
            option,
            value,
            "--out",
            tmp_path / "x.btf",
            match=f"{option} must",
        )


def test_enlarge_warns_when_the_photographs_do_not_show_the_sample_where_it_is_placed(tmp_path, capsys):
    def material(family, out):
        run_json(capsys, "material", "--family", family, "--size", "48x48", "--sampling", "dome1-13", "--out", out)

    material("wood", tmp_path / "wood.zarr")
    material("leather", tmp_path / "leather.zarr")
    region = ("--components", "16", "--region", "12,12,24,24", "--out", tmp_path / "s.btf")
    run_json(capsys, "compress", tmp_path / "wood.zarr", *region)
    for name in ("wood", "leather"):
        run_json(capsys, "constraints", tmp_path / f"{name}.zarr", "--kind", "top", "--out", tmp_path / name)

    def enlarge(cset, at):
        args = ("enlarge", tmp_path / "s.btf", tmp_path / cset, "--size", "48x48", "--sample-at", at)
        return run_json(capsys, *args, "--stages", "to", "--out", tmp_path / "r.btf", "--overwrite")

    right = enlarge("wood", "12,12")
    assert right["warnings"] == [] and right["placement"]["correlation"] > 0.9
    assert right["placement"]["best_at"] == [12, 12]
    moved = enlarge("wood", "4,20")
    assert moved["placement"]["best_at"] == [12, 12]
    assert moved["warnings"] == [
        f"the sample matches the photographs at 12,12 (correlation {moved['placement']['best']:.2f}) much better "
        f"than at --sample-at 4,20 ({moved['placement']['correlation']:.2f}): is --sample-at right?"
    ]
    other = enlarge("leather", "12,12")
    assert other["placement"]["best"] < 0.5
    assert "the sample does not appear in the photographs at --sample-at 12,12" in other["warnings"][0]
    # leather is darker than wood: its photograph's level warns too
    assert other["warnings"][1:] == [w for w in other["warnings"][1:] if w.startswith("constraint 0 (")]


def test_enlarge_warns_of_a_photograph_whose_level_disagrees_with_the_sample(tmp_path, capsys):
    run_json(
        capsys, "material", "--family", "wood", "--size", "48x48", "--sampling", "dome1-13", "--out", tmp_path / "m"
    )
    run_json(
        capsys, "compress", tmp_path / "m", "--components", "16", "--region", "12,12,24,24", "--out", tmp_path / "s"
    )
    run_json(capsys, "constraints", tmp_path / "m", "--kind", "random10", "--out", tmp_path / "good")
    shutil.copytree(tmp_path / "good", tmp_path / "bad")
    entries = json.loads((tmp_path / "bad" / "constraints.json").read_text())["constraints"]
    image = read_exr(tmp_path / "good" / entries[3]["image"])
    write_exr(tmp_path / "bad" / entries[3]["image"], image * 1e6, overwrite=True)  # another exposure's units
    write_exr(tmp_path / "bad" / entries[7]["image"], np.zeros_like(image), overwrite=True)  # a black frame

    def enlarge(cset):
        args = ("enlarge", tmp_path / "s", tmp_path / cset, "--size", "48x48", "--sample-at", "12,12")
        return run_json(capsys, *args, "--stages", "to", "--out", tmp_path / "r.btf", "--overwrite")

    good = enlarge("good")
    assert good["warnings"] == []
    assert all(abs(v - 1) < 0.01 for v in good["placement"]["levels"]), good["placement"]["levels"]
    bad = enlarge("bad")
    levels = bad["placement"]["levels"]
    assert levels[3] == pytest.approx(1e6, rel=0.01) and levels[7] < 0.1
    assert [w.split(" (")[0] for w in bad["warnings"]] == ["constraint 3", "constraint 7"], bad["warnings"]
    assert f"is {levels[3]:.3g} times as bright as the sample predicts" in bad["warnings"][0]


def test_enlarge_in_tiles_refuses_an_existing_output_before_copying_the_photographs(
    tmp_path, capsys, stores, monkeypatch
):
    assert main(["constraints", str(stores / "m.zarr"), "--kind", "top", "--out", str(tmp_path / "c")]) == 0
    capsys.readouterr()
    (tmp_path / "r.btf").mkdir()

    def copy(*_):
        raise AssertionError("the photographs were copied into the tiles' scratch store first")

    monkeypatch.setattr(enlarge_command, "windowed_constraint_set", copy)
    args = (stores / "m.btf", tmp_path / "c", "--size", "40x32", "--sample-at", "0,0", "--tile", "32")
    assert_one_line_error(capsys, "enlarge", *args, "--out", tmp_path / "r.btf", match="already exists")


def test_render_refuses_an_exposure_for_an_exr_that_it_would_ignore(tmp_path, capsys, stores):
    args = ("render", stores / "m.btf", "--exposure", "2", "--out", tmp_path / "r.exr")
    assert_one_line_error(capsys, *args, match="--exposure belongs to a .png output")
    assert not (tmp_path / "r.exr").exists()


def test_render_outside_the_btfs_directions_warns_that_it_extrapolates(tmp_path, capsys, stores):
    inside = run_json(
        capsys, "render", stores / "m.btf", "--view", "0,0", "--light", "30,15", "--out", tmp_path / "a.png"
    )
    assert inside["warnings"] == []
    code, out, err = run(capsys, "render", stores / "m.btf", "--light", "60,30", "--out", tmp_path / "b.png")
    assert code == 0 and (tmp_path / "b.png").exists()
    assert err.strip() == (
        f"btfdome render: warning: the light at 60.0 degrees lies outside {stores / 'm.btf'}'s lights "
        "(up to 30.0 degrees): the image extrapolates and is not measured data"
    )


def test_enlarge_takes_the_sample_position_the_constraints_were_rectified_with(tmp_path, capsys, stores):
    cset = tmp_path / "c"
    assert main(["constraints", str(stores / "m.zarr"), "--kind", "top", "--out", str(cset)]) == 0
    capsys.readouterr()
    args = ["enlarge", stores / "m.btf", cset, "--size", "40x32", "--out", tmp_path / "r.btf"]
    assert_one_line_error(capsys, *args, match="records no sample position; give --sample-at")
    index = json.loads((cset / "constraints.json").read_text())
    index["provenance"]["sample_at"] = [0, 0]
    (cset / "constraints.json").write_text(json.dumps(index))
    assert_one_line_error(capsys, *args, "--sample-at", "4,4", match="differs from 0,0, where")
    assert not (tmp_path / "r.btf").exists()
