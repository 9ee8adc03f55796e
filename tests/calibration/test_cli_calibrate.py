"""`btfdome calibrate`: JSON keys of the contract, updating one section, one-line errors for bad input."""

import json
import shutil

import cv2
import numpy as np

from calibration.calibfile import load_calibration, update_calibration
from calibration.light_files import read_lp
from tests.cli_helpers import assert_one_line_error, run, run_json

CHARUCO = [
    "--board",
    "charuco",
    "--squares",
    "8x8",
    "--square-mm",
    "25.4",
    "--marker-mm",
    "19.05",
    "--dictionary",
    "DICT_4X4_1000",
]


def test_camera_color_lights_pose_build_one_file(tmp_path, capsys, realdata):
    out = tmp_path / "calibration.json"
    cam = run_json(capsys, "calibrate", "camera", realdata / "charuco-lifecam-480", *CHARUCO, "--out", out)
    assert {"rms_px", "fx", "fy", "cx", "cy", "views_used", "rejected"} <= set(cam)
    assert abs(cam["fx"] / 679.4 - 1) < 0.01 and cam["views_used"] + len(cam["rejected"]) == 17
    assert (tmp_path / "calibration.residuals.png").stat().st_size > 0
    chrome = realdata / "chrome-sphere"
    images = [chrome / f"chrome.{i}.png" for i in (3, 0, 7)]
    mask = chrome / "chrome.mask.png"
    lp = tmp_path / "chrome.lp"
    lights = run_json(capsys, "calibrate", "lights", *images, "--sphere-mask", mask, "--out", out, "--lp-out", lp)
    d = np.array(lights["directions"])
    assert d.shape == (3, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    from_lp = read_lp(lp)
    np.testing.assert_array_equal(from_lp.directions, d)  # JSON and .lp both carry float64 exactly
    assert from_lp.names == ("chrome.3.png", "chrome.0.png", "chrome.7.png")
    assert lights["projection"] == "orthographic", "the camera section is of another image size"
    color = run_json(capsys, "calibrate", "color", realdata / "raw" / "colorchart.dng", "--out", out)
    assert len(color["delta_e"]) == 24 and color["delta_e_mean"] < 3.11
    assert len(color["delta_e_leave_one_out"]) == 24 and color["delta_e_mean_leave_one_out"] > color["delta_e_mean"]
    photo = realdata / "charuco-lifecam-480" / sorted(p.name for p in (realdata / "charuco-lifecam-480").iterdir())[0]
    pose = run_json(capsys, "calibrate", "pose", photo, "--names", "cam07", *CHARUCO, "--out", out)
    assert pose["extrinsics"]["cam07"]["residual_px"] < 1.0
    assert_one_line_error(
        capsys,
        "calibrate",
        "pose",
        photo,
        photo,
        "--names",
        "cam07",
        "cam07",
        *CHARUCO,
        "--out",
        out,
        match="camera name 'cam07' is given to 2 photos",
    )
    cal = load_calibration(out)
    assert cal.camera_matrix.shape == (3, 3) and cal.image_size == (640, 480)
    assert cal.color_matrix.shape == (3, 6) and cal.delta_e.shape == (24,)
    np.testing.assert_allclose(cal.light_directions, d)
    assert set(cal.extrinsics) == {"cam07"}
    # running camera again replaces only its own section
    code, summary, err = run(capsys, "calibrate", "camera", realdata / "charuco-lifecam-480", *CHARUCO, "--out", out)
    assert code == 0 and "RMS" in summary and "rejected" not in err
    again = load_calibration(out)
    np.testing.assert_allclose(again.light_directions, d)
    assert again.delta_e is not None and set(again.extrinsics) == {"cam07"}


def test_lights_with_matte_intensities(tmp_path, capsys, realdata):
    chrome, gray = realdata / "chrome-sphere", realdata / "gray-sphere"
    r = run_json(
        capsys,
        "calibrate",
        "lights",
        *[chrome / f"chrome.{i}.png" for i in range(4)],
        "--sphere-mask",
        chrome / "chrome.mask.png",
        "--matte",
        *[gray / f"gray.{i}.png" for i in range(4)],
        "--matte-mask",
        gray / "gray.mask.png",
        "--out",
        tmp_path / "c.json",
    )
    assert len(r["intensities"]) == 4 and abs(np.mean(r["intensities"]) - 1) < 1e-9
    assert 0 < r["matte_check_deg"]["median"] <= r["matte_check_deg"]["mean"] < 20
    assert 0 < r["matte_roughness"] < 0.5, "the grey sphere is fitted as rougher than Lambertian"
    assert load_calibration(tmp_path / "c.json").light_intensities.tolist() == r["intensities"]
    lambertian = run_json(
        capsys,
        "calibrate",
        "lights",
        *[chrome / f"chrome.{i}.png" for i in range(4)],
        "--sphere-mask",
        chrome / "chrome.mask.png",
        "--matte",
        *[gray / f"gray.{i}.png" for i in range(4)],
        "--matte-mask",
        gray / "gray.mask.png",
        "--matte-roughness",
        "0",
        "--out",
        tmp_path / "l.json",
    )
    assert lambertian["matte_roughness"] == 0 and lambertian["intensities"] != r["intensities"]
    small, black = tmp_path / "small.png", tmp_path / "black.png"
    cv2.imwrite(str(small), np.zeros((100, 100), np.uint8))
    cv2.imwrite(str(black), np.zeros((340, 512), np.uint8))
    greys = [gray / f"gray.{i}.png" for i in range(1, 4)]
    for bad, match in (
        (
            (
                "--matte-roughness",
                "-0.1",
                "--matte",
                *[gray / f"gray.{i}.png" for i in range(4)],
                "--matte-mask",
                gray / "gray.mask.png",
            ),
            "between 0",
        ),
        (("--matte-roughness", "0.2"), "needs --matte"),
        (
            ("--matte", small, *greys, "--matte-mask", gray / "gray.mask.png"),
            "small.png: image size 100x100 differs from the matte mask's 512x340",
        ),
        (("--matte", black, *greys, "--matte-mask", gray / "gray.mask.png"), "black.png: fewer than 10 usable pixels"),
    ):
        assert_one_line_error(
            capsys,
            "calibrate",
            "lights",
            *[chrome / f"chrome.{i}.png" for i in range(4)],
            "--sphere-mask",
            chrome / "chrome.mask.png",
            *bad,
            "--out",
            tmp_path / "x.json",
            match=match,
        )
    assert not (tmp_path / "x.json").exists()


def test_bad_input_exits_2_with_one_line(tmp_path, capsys, realdata):
    out = tmp_path / "calibration.json"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(capsys, "calibrate", "camera", empty, *CHARUCO, "--out", out, match="holds no images")
    assert_one_line_error(
        capsys, "calibrate", "camera", tmp_path / "absent", *CHARUCO, "--out", out, match="no such file"
    )
    assert_one_line_error(
        capsys,
        "calibrate",
        "camera",
        realdata / "chessboard-lifecam-480",
        *CHARUCO,
        "--out",
        out,
        match="no charuco board found in any of the 14 images",
    )
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    assert_one_line_error(capsys, "calibrate", "camera", junk, *CHARUCO, "--out", out, match="not a readable image")
    assert_one_line_error(
        capsys,
        "calibrate",
        "camera",
        realdata / "charuco-lifecam-480",
        "--squares",
        "8x8",
        "--square-mm",
        "25.4",
        "--dictionary",
        "DICT_5X5_9",
        "--out",
        out,
        match="unknown ArUco dictionary 'DICT_5X5_9'",
    )
    chrome = realdata / "chrome-sphere"
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros((340, 512), np.uint8))
    assert_one_line_error(
        capsys,
        "calibrate",
        "lights",
        chrome / "chrome.0.png",
        "--sphere-mask",
        black,
        "--out",
        out,
        match="mask is empty",
    )
    assert_one_line_error(capsys, "calibrate", "color", junk, "--out", out, match="junk.png")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "btfdome.constraints", "format_version": 1}))
    before = other.read_text()
    assert_one_line_error(
        capsys,
        "calibrate",
        "lights",
        chrome / "chrome.0.png",
        "--sphere-mask",
        chrome / "chrome.mask.png",
        "--out",
        other,
        match="not 'btfdome.calibration'",
    )
    assert other.read_text() == before
    assert_one_line_error(
        capsys, "calibrate", "pose", chrome / "chrome.0.png", *CHARUCO, "--out", out, match="no camera section"
    )
    no_distortion = tmp_path / "no-distortion.json"
    update_calibration(
        no_distortion,
        "camera",
        {"image_size": [512, 340], "distortion": None, "camera_matrix": [[500, 0, 256], [0, 500, 170], [0, 0, 1]]},
    )
    assert_one_line_error(
        capsys,
        "calibrate",
        "pose",
        chrome / "chrome.0.png",
        *CHARUCO,
        "--out",
        no_distortion,
        match="no camera section (intrinsics and distortion)",
    )
    assert_one_line_error(capsys, "calibrate", "camera", "--out", out, match="required")
    assert_one_line_error(
        capsys,
        "calibrate",
        "camera",
        realdata / "charuco-lifecam-480",
        "--squares",
        "1000x1000",
        "--square-mm",
        "25.4",
        "--out",
        out,
        match="needs 500000 markers but DICT_4X4_1000 has 1000",
    )
    assert not out.exists()


def test_lights_use_intrinsics_of_the_same_size(tmp_path, capsys, realdata):
    chrome = realdata / "chrome-sphere"
    out = tmp_path / "calibration.json"
    shutil.copy(chrome / "chrome.0.png", tmp_path / "a.png")
    k = np.array([[1000.0, 0, 255.5], [0, 1000.0, 169.5], [0, 0, 1]])
    update_calibration(out, "camera", {"image_size": [512, 340], "camera_matrix": k, "distortion": np.zeros(5)})
    persp = run_json(
        capsys, "calibrate", "lights", tmp_path / "a.png", "--sphere-mask", chrome / "chrome.mask.png", "--out", out
    )
    ortho = run_json(
        capsys,
        "calibrate",
        "lights",
        tmp_path / "a.png",
        "--sphere-mask",
        chrome / "chrome.mask.png",
        "--orthographic",
        "--out",
        out,
    )
    assert persp["projection"].startswith("perspective") and ortho["projection"] == "orthographic"
    angle = np.degrees(np.arccos(np.dot(persp["directions"][0], ortho["directions"][0])))
    assert 0.1 < angle < 10
