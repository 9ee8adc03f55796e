"""-v/--verbose: the module loggers' diagnostics on stderr; without it, the one-line messages only."""

import numpy as np

from btfcore.images import write_png
from pipeline.cli import main


def _calibrate_blank_photos(tmp_path):
    """`calibrate camera` arguments for two photos without a board (each is logged, then refused)."""
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(2):
        write_png(photos / f"blank{i}.png", np.full((60, 80, 3), 128, np.uint8))
    return [
        "calibrate",
        "camera",
        str(photos),
        "--squares",
        "5x5",
        "--square-mm",
        "3",
        "--out",
        str(tmp_path / "c.json"),
    ]


def test_without_verbose_a_refusal_is_one_line(tmp_path, capsys):
    assert main(_calibrate_blank_photos(tmp_path)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert "calibration.sections" not in err


def test_verbose_before_or_after_the_command_shows_the_module_loggers(tmp_path, capsys):
    args = _calibrate_blank_photos(tmp_path)
    assert main(["-v", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("btfdome: INFO: calibration.sections: no charuco board in") == 2, err
    assert main([*args[:2], "--verbose", *args[2:]]) == 2
    assert "btfdome: INFO: calibration.sections: no charuco board in" in capsys.readouterr().err
    assert main(args) == 2  # the next command without -v is quiet again
    assert "calibration.sections" not in capsys.readouterr().err
