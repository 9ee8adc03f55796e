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


def test_verbose_compress_and_enlarge_say_what_they_decide(tmp_path, capsys):
    def btfdome(*args):
        assert main([str(a) for a in args]) == 0
        return capsys.readouterr().err

    btfdome("material", "--family", "wood", "--size", "48x48", "--sampling", "dome1-13", "--out", tmp_path / "m")
    btfdome("constraints", tmp_path / "m", "--kind", "random10", "--out", tmp_path / "c")
    region = ("--components", "16", "--region", "12,12,24,24", "--out", tmp_path / "s.btf")
    err = btfdome("-v", "compress", tmp_path / "m", *region)
    assert "btfdome: INFO: synthesis.compress: the 507 x 576 log matrix is 1 MB in float32: exact SVD" in err, err
    assert "synthesis.compress: eps " in err and "16 components; singular values" in err, err
    enlarge = ("enlarge", tmp_path / "s.btf", tmp_path / "c", "--size", "48x48", "--sample-at", "12,12")
    err = btfdome("-v", *enlarge, "--out", tmp_path / "r.btf")
    for decision in (
        "held-out border: 4 texels wide (320 of the sample's 576 texels), synthesized from the 16x16 inside",
        "placement: correlation ",
        "blend noise per photograph row (from the sample's residuals): ",
        "held-out border: the nearest-neighbour correction searches the border's texels in ",
        "held-out border: 1 x the linear correction (ridge ",
        "held-out border: 0.5 x the linear correction (ridge ",
        "held-out border: 0 x the linear correction (ridge ",
        "held-out border: round 1 changes the mean ABRDF RMSE ",
        "self-estimate: the held-out border's error is ",
    ):
        assert f"btfdome: INFO: synthesis.enlarge: {decision}" in err, err
    assert "synthesis.enlarge" not in btfdome(*enlarge, "--out", tmp_path / "q.btf")


def test_verbose_constraints_export_render_and_rectify_say_what_they_decide(tmp_path, capsys):
    def btfdome(*args):
        assert main([str(a) for a in args]) == 0
        return capsys.readouterr().err

    m, s = tmp_path / "m", tmp_path / "s.btf"
    btfdome("material", "--family", "wood", "--size", "40x40", "--sampling", "dome1-13", "--out", m)
    btfdome("compress", m, "--components", "16", "--region", "12,12,16,16", "--out", s)
    err = btfdome("-v", "constraints", m, "--kind", "random10", "--seed", "3", "--out", tmp_path / "c")
    decision = "random10: top (view 0, light 0), then 9 of the other 168 (view, light) pairs of m drawn with seed 3: "
    assert f"btfdome: INFO: synthesis.constraints: {decision}view " in err, err
    err = btfdome("-v", "export", s, "--out", tmp_path / "x.btf")
    for decision in (
        "colour model 11: the BTF (k = 16, eps ",
        "re-fit, channel Y: singular values ",
        "re-fit error per image: median ",
    ):
        assert f"btfdome: INFO: synthesis.ubo2014: {decision}" in err, err
    err = btfdome("-v", "export", s, "--color-model", "12", "--out", tmp_path / "x12.btf")
    assert "synthesis.ubo2014: colour model 12: the BTF's U (per channel) and its SV" in err, err
    err = btfdome("-v", "render", s, "--view", "30,0", "--light", "0,0", "--out", tmp_path / "r.png")
    directions = (
        "view 30.0,0.0: interpolated between the source's views 12 (30.0,345.0) x 0.500, 1 (30.0,15.0) x 0.500; "
        "light 0.0,0.0: the source's light 0 (0.0,0.0)"
    )
    assert f"btfdome: INFO: pipeline.commands.render: {directions}\n" in err, err
    assert "btfdome: INFO: synthesis.render: exposure " in err and "(automatic: the luminance's 99th" in err, err
    outside = tmp_path / "outside"
    btfdome("photograph", m, "--kind", "top", "--board-photos", "4", "--camera-size", "640x480", "--out", outside)
    board = ("--squares", "10x10", "--square-mm", "2", "--marker-mm", "1.5")
    btfdome("calibrate", "camera", outside / "board", *board, "--out", tmp_path / "cal.json")
    rectify = ["rectify", "--photo-list", outside / "photos" / "photos.json", "--calibration", tmp_path / "cal.json"]
    rectify += ["--sample", s, "--texels", "40x40", *board, "--sample-at", "12,12"]
    err = btfdome("-v", *rectify, "--out", tmp_path / "r")
    for part in (
        "btfdome: INFO: reprojection.photos: photo00.dng: camera at ",
        "mm from the sample's centre; a flash at the camera; radiometric scale ",
        "invalid: 0.0% saturated or outside the photo, ",
        "first-order correction, gains ",
    ):
        assert part in err, err
    quiet = btfdome(*rectify, "--out", tmp_path / "q")
    quiet += btfdome("render", s, "--out", tmp_path / "q.png") + btfdome("export", s, "--out", tmp_path / "q.btf")
    quiet += btfdome("constraints", m, "--kind", "top", "--out", tmp_path / "qc")
    for module in ("reprojection.photos", "synthesis.render", "synthesis.ubo2014", "synthesis.constraints", "commands"):
        assert module not in quiet, quiet
