"""Camera geometry on the three real board sets, outlier rejection, and the pose of a half-hidden board."""

import cv2
import numpy as np
import pytest

from btfcore.errors import DataError, InputError
from calibration.geometric import (
    board_pose,
    board_spec,
    calibrate_camera,
    detect_board,
    quality_warnings,
    reprojection_residuals,
)

#: Reference focal lengths from plain OpenCV on the ChArUco sets (realdata README), and how close we must be.
REFERENCE_FX = {"charuco-lifecam-1280": 1127.5, "charuco-lifecam-480": 679.4}
FX_RELATIVE_TOLERANCE = 0.01
#: The chessboard set (same camera model, 640x480, maybe another focus) against the ChArUco 480 focal length.
CHESSBOARD_FX_RELATIVE_TOLERANCE = 0.05
#: Pose of the board with its middle hidden vs the whole board: rotation (deg) and translation (relative).
POSE_ANGLE_DEG, POSE_T_RELATIVE = 0.3, 0.005
#: Pixel noise added to one view to make it an outlier.
OUTLIER_NOISE_PX = 2.0

CHARUCO = dict(kind="charuco", squares=(8, 8), square_mm=25.4, marker_mm=19.05, dictionary="DICT_4X4_1000")


def _detections(folder, spec):
    files = sorted(p for p in folder.iterdir() if p.suffix in (".jpg", ".png"))
    return [detect_board(cv2.imread(str(f)), spec) for f in files], [f.name for f in files]


@pytest.fixture(scope="module")
def charuco480(realdata):
    spec = board_spec(**CHARUCO)
    dets, names = _detections(realdata / "charuco-lifecam-480", spec)
    return spec, dets, names


def _check_reported(cal, n_views):
    assert cal.view_rms_px.shape == (n_views,) and np.all(np.isfinite(cal.view_rms_px))
    assert cal.used.sum() + len(cal.rejected) == n_views
    assert set(cal.rejected) == {n for n, u in zip(cal.names, cal.used) if not u}
    assert cal.std["fx"] > 0 and cal.cross_validation_px["mean"] > 0


@pytest.mark.parametrize("folder", sorted(REFERENCE_FX))
def test_charuco_sets_match_the_reference(realdata, folder):
    spec = board_spec(**CHARUCO)
    dets, names = _detections(realdata / folder, spec)
    cal = calibrate_camera(dets, names)
    _check_reported(cal, len(dets))
    assert abs(cal.intrinsics.fx / REFERENCE_FX[folder] - 1) < FX_RELATIVE_TOLERANCE
    assert abs(cal.intrinsics.fy / REFERENCE_FX[folder] - 1) < FX_RELATIVE_TOLERANCE
    assert 0 < cal.rms_px < 0.3


def test_chessboard_set(realdata):
    spec = board_spec("chessboard", (11, 11), 25.4)
    assert spec.inner_corners == (10, 10)
    dets, names = _detections(realdata / "chessboard-lifecam-480", spec)
    assert all(len(d) == 100 for d in dets)
    cal = calibrate_camera(dets, names)
    _check_reported(cal, len(dets))
    assert abs(cal.intrinsics.fx / REFERENCE_FX["charuco-lifecam-480"] - 1) < CHESSBOARD_FX_RELATIVE_TOLERANCE
    plain = calibrate_camera(dets, names, reject=False)
    assert not plain.rejected and plain.used.all()
    assert cal.rms_px <= plain.rms_px


def test_a_noisy_view_is_rejected(charuco480, rng):
    _, dets, names = charuco480
    bad = dets[3]
    noisy = type(bad)(
        bad.image_points + rng.normal(scale=OUTLIER_NOISE_PX, size=bad.image_points.shape).astype(np.float32),
        bad.object_points,
        bad.ids,
        bad.image_size,
    )
    cal = calibrate_camera(dets[:3] + [noisy] + dets[4:], names)
    assert names[3] in cal.rejected and not cal.used[3]
    assert abs(cal.intrinsics.fx / REFERENCE_FX["charuco-lifecam-480"] - 1) < FX_RELATIVE_TOLERANCE


def test_residuals_match_a_numpy_pinhole(charuco480, rng):
    _, dets, names = charuco480
    cal = calibrate_camera(dets, names, reject=False)
    k = cal.intrinsics
    zero_dist = type(k)(k.camera_matrix, np.zeros(5), k.image_size)
    r, t = cal.rotations[names[0]], cal.translations[names[0]]
    cam = dets[0].object_points.astype(np.float64) @ r.T + t
    uv = cam[:, :2] / cam[:, 2:] * [k.fx, k.fy] + [k.cx, k.cy]
    got = reprojection_residuals(dets[0], cv2.Rodrigues(r)[0], t, zero_dist)
    np.testing.assert_allclose(got, uv - dets[0].image_points, atol=1e-3)


def test_pose_with_the_middle_of_the_board_hidden(realdata, charuco480):
    spec, dets, names = charuco480
    cal = calibrate_camera(dets, names, reject=False)
    image = cv2.imread(str(realdata / "charuco-lifecam-480" / names[0]))
    r_full, t_full, res_full = board_pose(image, spec, cal.intrinsics)
    # cover the middle 4x4 squares, as the sample would, with a flat grey patch
    s = spec.square_mm
    middle = np.array([[2 * s, 2 * s, 0], [6 * s, 2 * s, 0], [6 * s, 6 * s, 0], [2 * s, 6 * s, 0]])
    quad, _ = cv2.projectPoints(
        middle, cv2.Rodrigues(r_full)[0], t_full, cal.intrinsics.camera_matrix, cal.intrinsics.distortion
    )
    hidden = image.copy()
    cv2.fillConvexPoly(hidden, np.round(quad.reshape(-1, 2)).astype(np.int32), (128, 128, 128))
    found = detect_board(hidden, spec)
    assert len(found) < len(dets[0]) - 4, "the grey patch should hide the middle corners"
    r, t, res = board_pose(hidden, spec, cal.intrinsics)
    angle = np.degrees(np.arccos(np.clip((np.trace(r.T @ r_full) - 1) / 2, -1, 1)))
    assert angle < POSE_ANGLE_DEG
    assert np.linalg.norm(t - t_full) / np.linalg.norm(t_full) < POSE_T_RELATIVE
    assert 0 < res < 1.0 and 0 < res_full < 1.0


def test_bad_boards_and_images():
    with pytest.raises(InputError, match="unknown ArUco dictionary 'DICT_9X9_1'"):
        board_spec("charuco", (8, 8), 25.4, dictionary="DICT_9X9_1")
    with pytest.raises(InputError, match="smaller than the square"):
        board_spec("charuco", (8, 8), 25.4, marker_mm=30)
    with pytest.raises(InputError, match="unknown board"):
        board_spec("circles", (8, 8), 25.4)
    blank = np.full((120, 160), 200, np.uint8)
    with pytest.raises(DataError, match="ChArUco corners"):
        detect_board(blank, board_spec(**CHARUCO))
    with pytest.raises(DataError, match="chessboard"):
        detect_board(blank, board_spec("chessboard", (11, 11), 25.4))
    with pytest.raises(DataError, match="at least"):
        calibrate_camera([])


def test_a_real_calibration_is_well_determined(charuco480):
    spec, dets, names = charuco480
    assert quality_warnings(calibrate_camera(dets, names)) == []


def test_quality_bounds_name_each_figure_beyond_them():
    from types import SimpleNamespace

    from calibration.geometric import Intrinsics

    k = Intrinsics(np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]]), np.zeros(5), (320, 240))
    good = SimpleNamespace(
        intrinsics=k,
        std={"fx": 1.0, "fy": 1.0, "cx": 1.0, "cy": 1.0},
        cross_validation_px={"mean": 2.0, "max": 4.0},
    )
    assert quality_warnings(good) == []
    bad = SimpleNamespace(
        intrinsics=k,
        std={"fx": 99.0, "fy": 1.0, "cx": 1.0, "cy": 8.7},
        cross_validation_px={"mean": 98.0, "max": 300.0},
    )
    warnings = quality_warnings(bad)
    assert len(warnings) == 3
    assert warnings[0].startswith("the two half-set calibrations disagree by 98.0 px")
    assert warnings[1].startswith("fx = 300.0 +- 99.0 px") and warnings[2].startswith("cy +- 8.7 px")
    assert warnings[-1].endswith("take more photos of the board, tilted and filling the frame")
