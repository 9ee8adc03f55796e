"""Relight .lp and .dome light files: exact round trips, the variants labs write, one-line refusals."""

import json

import numpy as np
import pytest

from btfcore.directions import sampling
from btfcore.errors import FormatError
from calibration.light_files import read_dome, read_light_file, read_lp, write_dome, write_lp
from tests.cli_helpers import assert_one_line_error, run_json


@pytest.fixture
def directions(rng):
    d = rng.normal(size=(12, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.1
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_lp_write_then_read_is_exact_and_rewrites_the_same_bytes(tmp_path, directions):
    names = [f"img_{i:03d}.jpg" for i in range(len(directions) - 1)] + ["with space.jpg"]
    write_lp(tmp_path / "a.lp", directions, names)
    back = read_lp(tmp_path / "a.lp")
    np.testing.assert_array_equal(back.directions, directions)
    assert back.names == tuple(names)
    write_lp(tmp_path / "b.lp", back.directions, back.names)
    assert (tmp_path / "b.lp").read_bytes() == (tmp_path / "a.lp").read_bytes()
    assert (tmp_path / "a.lp").read_text().splitlines()[0] == str(len(directions))


@pytest.mark.parametrize(
    "text, names",
    [
        ("3\nimg1.jpg 0.1 0.2 0.97\nimg2.jpg -0.5 0 0.8\nimg3.jpg 0 0.5 0.8\n", ("img1.jpg", "img2.jpg", "img3.jpg")),
        ("img1.jpg\t0.1\t0.2\t0.97\nimg2.jpg  -0.5 0  0.8\r\nimg3.jpg 0 0.5 0.8", ("img1.jpg", "img2.jpg", "img3.jpg")),
        ("3\n0.1 0.2 0.97\n-0.5 0 0.8\n0 0.5 0.8\n\n", None),
        ("0.1 0.2 0.97\n-5e-1 0 8E-1\n+0 .5 0.8\n", None),
        (
            "3\nIMG 01.JPG 0.1 0.2 0.97\nIMG 02.JPG -0.5 0 0.8\nIMG 03.JPG 0 0.5 0.8\n",
            ("IMG 01.JPG", "IMG 02.JPG", "IMG 03.JPG"),
        ),
    ],
    ids=["relight", "no-count-tabs-crlf", "no-names", "number-forms", "names-with-spaces"],
)
def test_lp_variants_labs_write(tmp_path, text, names):
    (tmp_path / "l.lp").write_text(text)
    f = read_lp(tmp_path / "l.lp")
    np.testing.assert_array_equal(f.directions, [[0.1, 0.2, 0.97], [-0.5, 0, 0.8], [0, 0.5, 0.8]])
    assert f.names == names


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("3\na.jpg 0 0 1\nb.jpg 0 1\nc.jpg 1 0 0\n", 3, "three numbers"),
        ("3\na.jpg 0 0 1\nb.jpg 0 1 0\n", 1, "says 3 lights but lists 2"),
        ("2\na.jpg 0 0 1\nb.jpg 0 0 0\n", 3, "not a direction"),
        ("lights\na.jpg 0 0 1\n", 1, "number of lights"),
        ("0\n", 1, "1 to 1000"),
        ("2\na.jpg 0 0 1\n0 1 0\n", 3, "give all or none"),
        ("2\na.jpg 0 0 1\nb.jpg 0 x 1\n", 3, "three numbers"),
        ("2\na.jpg 0 0 -1\nb.jpg 0.5 0 0.866\n", 2, "points below the sample plane"),
    ],
    ids=[
        "short-line",
        "count-mismatch",
        "zero-direction",
        "bad-count",
        "zero-count",
        "mixed-names",
        "not-a-number",
        "below",
    ],
)
def test_a_malformed_lp_file_exits_2_naming_the_line(tmp_path, capsys, text, line, words):
    (tmp_path / "bad.lp").write_text(text)
    with pytest.raises(FormatError, match=f"line {line}: .*{words}"):
        read_lp(tmp_path / "bad.lp")
    bad = str(tmp_path / "bad.lp")
    assert_one_line_error(capsys, "calibrate", "lights-file", bad, "--out", tmp_path / "c.json", match=f"line {line}")


def test_a_folder_or_a_missing_source_is_named_for_what_it_is(tmp_path, capsys):
    (tmp_path / "lights").mkdir()
    out = tmp_path / "c.json"
    assert_one_line_error(capsys, "calibrate", "lights-file", tmp_path / "lights", "--out", out, match="is a folder")
    match = "nope.btf: no such file or folder"
    assert_one_line_error(capsys, "import", tmp_path / "nope.btf", "--out", tmp_path / "x", match=match)


def test_dome_write_then_read_is_exact(tmp_path, directions, rng):
    dome = {
        "label": "Dome I",
        "notes": "rings of 151",
        "imageWidth": 36.5,
        "domeDiameter": 1300.0,
        "verticalOffset": 12.25,
        "lightConfiguration": "spherical",
        "positionsSphere": rng.normal(size=directions.shape) * 600,
        "positions3d": rng.normal(size=directions.shape) * 600,
        "ledAdjust": rng.uniform(0.8, 1.2, directions.shape),
    }
    write_dome(tmp_path / "a.dome", directions, dome=dome)
    back = read_dome(tmp_path / "a.dome")
    np.testing.assert_array_equal(back.directions, directions)
    np.testing.assert_array_equal(back.positions, dome["positionsSphere"])
    for key in ("positionsSphere", "positions3d", "ledAdjust"):
        np.testing.assert_array_equal(back.dome[key], dome[key])
    assert {k: back.dome[k] for k in ("label", "notes", "imageWidth", "domeDiameter", "verticalOffset")} == {
        k: dome[k] for k in ("label", "notes", "imageWidth", "domeDiameter", "verticalOffset")
    }
    write_dome(tmp_path / "b.dome", back.directions, dome=back.dome)
    assert (tmp_path / "b.dome").read_bytes() == (tmp_path / "a.dome").read_bytes()


def test_a_relight_dome_file_reads(tmp_path):
    """As Relight's Dome::toJson writes it (Qt's indented JSON, empty arrays where nothing was computed)."""
    obj = {
        "directions": [{"x": 0.1, "y": 0.2, "z": 0.97}, {"x": -0.5, "y": 0, "z": 0.8}],
        "domeDiameter": 0,
        "imageWidth": 0,
        "label": "",
        "ledAdjust": [],
        "lightConfiguration": "directional",
        "notes": "",
        "positions3d": [],
        "positionsSphere": [],
        "verticalOffset": 0,
    }
    (tmp_path / "r.dome").write_text(json.dumps(obj, indent=4))
    f = read_light_file(tmp_path / "r.dome")
    np.testing.assert_array_equal(f.directions, [[0.1, 0.2, 0.97], [-0.5, 0, 0.8]])
    assert f.positions is None and f.names is None


@pytest.mark.parametrize(
    "text, line",
    [
        ('{\n  "directions": [\n    {"x": 0, "y": 0, "z": 1},\n    {"x": 0, "y": 0}\n  ]\n}\n', 4),
        ('{\n  "directions": [\n    {"x": 0, "y": 0, "z": 1}\n    {"x": 1, "y": 0, "z": 0}\n  ]\n}\n', 4),
        ('{\n  "lightConfiguration": "laser",\n  "directions": [{"x": 0, "y": 0, "z": 1}]\n}\n', 2),
        ('{\n  "directions": [\n    {"x": 0, "y": 0, "z": 1},\n    {"x": 0, "y": 0, "z": 0}\n  ]\n}\n', 4),
        ('{\n  "directions": [\n    {"x": 0, "y": 0, "z": 1},\n    {"x": 0, "y": 0.1, "z": -1}\n  ]\n}\n', 4),
    ],
    ids=["missing-z", "json-syntax", "configuration", "zero-direction", "below"],
)
def test_a_malformed_dome_file_exits_2_naming_the_line(tmp_path, capsys, text, line):
    (tmp_path / "bad.dome").write_text(text)
    with pytest.raises(FormatError, match=f"line {line}:"):
        read_dome(tmp_path / "bad.dome")
    bad = str(tmp_path / "bad.dome")
    assert_one_line_error(capsys, "calibrate", "lights-file", bad, "--out", tmp_path / "c.json", match=f"line {line}")


def test_dome1_directions_survive_lp_and_dome(tmp_path):
    d = sampling("dome1").directions
    write_lp(tmp_path / "d.lp", d)
    write_dome(tmp_path / "d.dome", read_lp(tmp_path / "d.lp").directions)
    np.testing.assert_array_equal(read_dome(tmp_path / "d.dome").directions, d)


def test_calibrate_lights_file_writes_the_section_and_an_lp(tmp_path, capsys, directions):
    write_lp(tmp_path / "in.lp", directions * 2.0, [f"i{i}.jpg" for i in range(len(directions))])
    out = run_json(
        capsys,
        "calibrate",
        "lights-file",
        tmp_path / "in.lp",
        "--out",
        tmp_path / "c.json",
        "--lp-out",
        tmp_path / "o.lp",
    )
    np.testing.assert_allclose(out["directions"], directions, rtol=1e-15, atol=1e-15)
    assert (tmp_path / "o.lp").read_bytes() == (tmp_path / "in.lp").read_bytes()
    section = json.loads((tmp_path / "c.json").read_text())["lights"]
    np.testing.assert_allclose(section["directions"], directions, rtol=1e-15, atol=1e-15)
    assert section["images"][0] == "i0.jpg"
