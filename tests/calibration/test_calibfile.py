"""calibration.json: sections are updated independently; other formats and newer versions are refused."""

import json

import numpy as np
import pytest

from btfcore.errors import FormatError, InputError
from calibration.calibfile import FORMAT, FORMAT_VERSION, load_calibration, update_calibration


def test_update_keeps_other_sections_and_loads_arrays(tmp_path, rng):
    path = tmp_path / "calibration.json"
    k = np.array([[1000.0, 0, 320], [0, 1001.0, 240], [0, 0, 1]])
    update_calibration(path, "camera", {"image_size": [640, 480], "camera_matrix": k, "distortion": np.zeros(5)})
    r, t = np.eye(3), rng.normal(size=3)
    update_calibration(path, "extrinsics", {"cam0": {"R": r, "t": t}})
    directions = rng.normal(size=(4, 3))
    update_calibration(path, "lights", {"directions": directions, "intensities": np.ones(4)})
    update_calibration(path, "camera", {"image_size": [640, 480], "camera_matrix": 2 * k, "distortion": np.ones(5)})
    cal = load_calibration(path)
    assert cal.image_size == (640, 480)
    np.testing.assert_array_equal(cal.camera_matrix, 2 * k)
    np.testing.assert_array_equal(cal.distortion, np.ones(5))
    np.testing.assert_array_equal(cal.extrinsics["cam0"][1], t)
    np.testing.assert_array_equal(cal.light_directions, directions)
    assert cal.color_matrix is None and cal.delta_e is None
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and doc["format_version"] == FORMAT_VERSION
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary file was left behind"


def test_other_formats_and_newer_versions_are_refused(tmp_path):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "btfdome.constraints", "format_version": 1}))
    with pytest.raises(FormatError, match="not 'btfdome.calibration'"):
        load_calibration(other)
    with pytest.raises(FormatError):
        update_calibration(other, "color", {"matrix": np.eye(3)})
    assert json.loads(other.read_text())["format"] == "btfdome.constraints", "a refused file must stay untouched"
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION + 1}))
    with pytest.raises(FormatError, match="newer"):
        load_calibration(newer)
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(FormatError, match="not a readable JSON"):
        load_calibration(broken)
    with pytest.raises(InputError, match="no such"):
        load_calibration(tmp_path / "absent.json")


def test_damaged_shapes_are_refused(tmp_path):
    path = tmp_path / "c.json"
    update_calibration(path, "camera", {"camera_matrix": [[1, 0], [0, 1]]})
    with pytest.raises(FormatError, match="camera_matrix"):
        load_calibration(path)


@pytest.mark.parametrize("columns", [3, 4, 5, 6])
def test_colour_matrices_of_the_three_models_load(tmp_path, columns):
    path = tmp_path / "c.json"
    update_calibration(path, "color", {"matrix": np.ones((3, columns))})
    if columns == 5:
        with pytest.raises(FormatError, match=r"expected \(3, 3\), \(3, 4\) or \(3, 6\)"):
            load_calibration(path)
    else:
        assert load_calibration(path).color_matrix.shape == (3, columns)


@pytest.mark.parametrize(
    "camera, match",
    [
        ({"camera_matrix": "x"}, "'camera_matrix' is not an array of numbers"),
        ({"camera_matrix": [[0, 0, 320], [0, 0, 240], [0, 0, 1]]}, "focal lengths fx = 0, fy = 0 must be positive"),
        ({"camera_matrix": [[float("nan")] * 3] * 3}, "NaN or infinite"),
        ({"image_size": "big"}, "'image_size' must be [width, height]"),
        ([1, 2], "section 'camera' is not an object"),
    ],
)
def test_a_damaged_camera_section_is_refused_in_one_line(tmp_path, camera, match):
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, "camera": camera}))
    with pytest.raises(FormatError, match=match.replace("[", r"\[").replace("(", r"\(")):
        load_calibration(path)


def test_a_folder_is_not_a_calibration_file(tmp_path):
    with pytest.raises(InputError, match="is a folder, not a calibration file"):
        load_calibration(tmp_path)
