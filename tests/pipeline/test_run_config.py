"""The run configuration: checked by the stages' own parameter objects, before anything runs."""

import pytest

from btfcore.errors import InputError
from pipeline.dome_run import dome_stages, stage_names
from pipeline.run_config import check_run_config
from tests.cli_helpers import assert_one_line_error


def _document(tmp_path, **changes):
    """A valid configuration whose files exist under `tmp_path`; `changes` = {section: {key: value}}."""
    for name in ("flat", "top.dng", "p1.dng", "board0.dng"):
        (tmp_path / name).touch()
    board = {"squares": [10, 10], "square_mm": 3.0}
    document = {
        "dome": {"port": "dome-port", "drop_dir": "drop", "sampling": "dome1-13", "brackets": 1},
        "flatfield": {"session": "flat", "radiance": 0.5},
        "holder": dict(board),
        "sample": {"texels": [64, 64], "pitch_mm": 0.2},
        "constraints": {
            "photos": ["top.dng", "p1.dng"],
            "nominal": ["0,0/0,0", "30,15/30,195"],
            "light_positions": ["flash", [0.4, -0.2, 0.5]],
            "calibration_photos": ["board0.dng"],
            "texels": [128, 128],
            "sample_at": [32, 32],
            "holder": {"squares": [10, 10], "square_mm": 13.0},
        },
    }
    for section, values in changes.items():
        document[section] = {**document[section], **values}
    return document


def test_the_stage_names_that_force_takes_are_the_runs_stages_in_order(tmp_path):
    (tmp_path / "truth.zarr").mkdir()
    for document, evaluate in (
        (_document(tmp_path), False),
        ({**_document(tmp_path), "evaluation": {"truth": "truth.zarr"}}, True),
    ):
        names = tuple(s.name for s in dome_stages(check_run_config(document, tmp_path)))
        assert names == stage_names(evaluate) and names[-1] == ("evaluate" if evaluate else "enlarge")


def test_a_good_configuration_resolves_paths_and_a_relative_port(tmp_path):
    config = check_run_config(_document(tmp_path), tmp_path)
    assert config["dome"]["port"] == str(tmp_path / "dome-port")
    assert config["dome"]["drop_dir"] == str(tmp_path / "drop")
    url = check_run_config(_document(tmp_path, dome={"port": "rfc2217://dome.lab:4000"}), tmp_path)
    assert url["dome"]["port"] == "rfc2217://dome.lab:4000"
    absolute = check_run_config(_document(tmp_path, dome={"port": "/dev/ttyUSB0"}), tmp_path)
    assert absolute["dome"]["port"] == "/dev/ttyUSB0"


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"constraints": {"nominal": ["0,0/0,0", "45,105/0,0"]}}, "its view lies outside .*'dome1-13'"),
        ({"constraints": {"nominal": ["0,0/60,0", "0,0/0,0"]}}, "its light lies outside"),
        ({"constraints": {"nominal": ["0,0", "0,0/0,0"]}}, "is not VIEW/LIGHT"),
        ({"dome": {"brackets": 0}}, r"\[dome\]: brackets must be a positive whole number"),
        ({"dome": {"sampling": "dome7"}}, "dome7"),
        ({"dome": {"command_timeout_s": 0.0}}, "command-timeout must be positive"),
        ({"sample": {"texels": [64, 200]}}, "does not fit on a board"),
        ({"sample": {"texels": [64, 120]}}, "covers the outer 2 rings of the board's"),
        ({"holder": {"square_mm": -1.0}}, "square"),
    ],
)
def test_values_a_stage_would_refuse_are_refused_before_the_run(tmp_path, changes, message):
    with pytest.raises(InputError, match=message):
        check_run_config(_document(tmp_path, **changes), tmp_path)


def test_run_on_a_folder_says_it_is_a_folder_not_a_missing_file(tmp_path, capsys):
    folder = tmp_path / "wood.zarr"
    folder.mkdir()
    match = f"{folder} is a folder, not a configuration file (a TOML file: see docs/run.md)"
    assert_one_line_error(capsys, "run", folder, match=match)
    assert_one_line_error(capsys, "run", tmp_path / "absent.toml", match="no such configuration file")
