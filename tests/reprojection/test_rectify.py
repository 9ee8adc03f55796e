"""Rectification against the simulator's known cameras, and against the numpy reference."""

import numpy as np
import pytest

from btfcore.directions import dome1_geometry, from_theta_phi
from btfcore.errors import InputError
from reprojection.geometry import PinholeCamera, TexelGrid, board_to_world, camera_from_board_pose
from reprojection.rectify import (
    light_directions,
    photo_window,
    rectify,
    rectify_reference,
    supersampling,
    view_directions,
)
from simulators.camera import SampleHolder, dome_cameras, render_scene

#: Smooth textures survive render + rectify up to interpolation blur: relative RMS error.
ROUND_TRIP_RTOL = 0.03
#: OpenCV remap quantizes positions to 1/32 px; against the exact reference, relative to the value range.
REFERENCE_ATOL = 0.01
MASK_AGREEMENT = 0.99
#: Random texels of ~5 px read with the inset footprint: relative RMS error (measured 3e-4; 0.05 without
#: the inset, where every texel mixes in its neighbours' edge pixels).
INSET_RTOL = 0.005
#: `PinholeCamera.project` (numpy) against `cv2.projectPoints`, pixels (measured 5e-13).
PROJECT_TOLERANCE_PX = 1e-9


def _smooth_texture(rng, shape):
    import cv2

    t = rng.random((shape[0] // 4, shape[1] // 4, 3)).astype(np.float32)
    return 0.2 + 0.6 * cv2.resize(t, shape[::-1], interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _camera(model):
    return PinholeCamera((model.width, model.height), model.K, model.distortion, model.R, model.t)


@pytest.mark.parametrize("theta, size", [(0, (320, 240)), (30, (320, 240)), (60, (640, 480))])
def test_render_then_rectify_gives_the_texture_back(rng, theta, size):
    holder = SampleHolder(sample_size_mm=(48.0, 48.0), squares=(8, 8), square_mm=8.0, marker_mm=6.0)
    view = from_theta_phi(theta, 40)
    model = dome_cameras(dome1_geometry(), view[None], width=size[0], height=size[1], holder=holder)[0]
    texture = _smooth_texture(rng, (48, 48))
    image = render_scene(model, holder, texture, from_theta_phi(0, 0), supersample=4)
    grid = TexelGrid(48, 48, 1.0)
    result = rectify(image, _camera(model), grid)
    assert result.valid.all()
    inner = (slice(2, -2), slice(2, -2))  # edge texels mix with the board
    err = np.sqrt(np.mean((result.values[inner] - texture[inner]) ** 2)) / texture.mean()
    assert err < ROUND_TRIP_RTOL


def test_matches_the_numpy_reference(rng):
    model = dome_cameras(dome1_geometry(), from_theta_phi(45, 120)[None], width=200, height=150)[0]
    camera = _camera(model)
    image = rng.random((150, 200, 3)).astype(np.float32)
    invalid = rng.random((150, 200)) < 0.01
    grid = TexelGrid(30, 40, 1.5)
    for s in (1, 3):
        fast = rectify(image, camera, grid, invalid=invalid, supersample=s)
        ref = rectify_reference(image, camera, grid, invalid=invalid, supersample=s)
        both = fast.valid & ref.valid
        assert np.abs(fast.values[both] - ref.values[both]).max() < REFERENCE_ATOL
        assert np.mean(fast.valid == ref.valid) > MASK_AGREEMENT


@pytest.mark.parametrize("grid", [TexelGrid(30, 40, 1.5), TexelGrid(200, 200, 2.0)], ids=["inside", "beyond"])
def test_a_photo_cropped_to_its_window_rectifies_to_the_same_texels(rng, grid):
    """The window holds every pixel the interpolation reads (also where texels fall off the photo, "beyond"):
    bit-identical texels and validity from the crop; a crop elsewhere is refused."""
    model = dome_cameras(dome1_geometry(), from_theta_phi(45, 120)[None], width=200, height=150)[0]
    camera = _camera(model)
    image = rng.random((150, 200, 3)).astype(np.float32)
    invalid = rng.random((150, 200)) < 0.01
    x0, y0, x1, y1 = window = photo_window(camera, grid)
    if grid.rows == 30:
        assert (x1 - x0) * (y1 - y0) < 0.5 * image.shape[0] * image.shape[1]
    whole = rectify(image, camera, grid, invalid=invalid)
    crop = rectify(image[y0:y1, x0:x1], camera, grid, invalid=invalid[y0:y1, x0:x1], window=window)
    np.testing.assert_array_equal(crop.values, whole.values)
    np.testing.assert_array_equal(crop.valid, whole.valid)
    with pytest.raises(ValueError, match="window"):
        rectify(image[y0:y1, x0:x1], camera, grid, window=(x0 + 1, y0, x1 + 1, y1))


def test_texels_outside_the_photo_are_invalid():
    model = dome_cameras(dome1_geometry(), from_theta_phi(0, 0)[None], width=64, height=48)[0]
    grid = TexelGrid(200, 200, 2.0)  # 40 cm: far larger than the view
    result = rectify(np.ones((48, 64, 3), np.float32), _camera(model), grid)
    assert result.valid[100, 100] and not result.valid[0, 0] and not result.valid.all()


def test_supersampling_follows_the_pixels_per_texel():
    model = dome_cameras(dome1_geometry(), from_theta_phi(0, 0)[None], width=640, height=480)[0]
    camera = _camera(model)
    assert supersampling(camera, TexelGrid(10, 10, 0.1)) == 1  # texels smaller than pixels
    assert supersampling(camera, TexelGrid(10, 10, 5.0)) > 2


def test_board_pose_convention_matches_the_simulator():
    holder = SampleHolder()
    model = dome_cameras(dome1_geometry(), from_theta_phi(37.5, 200)[None], width=320, height=240)[0]
    R_bw, t_bw = board_to_world(holder.board_size_mm)
    sim_R, sim_t = holder.board_to_world()
    np.testing.assert_allclose(R_bw, sim_R)
    np.testing.assert_allclose(t_bw, sim_t)
    R_board, t_board = model.R @ R_bw, model.R @ t_bw + model.t
    camera = camera_from_board_pose((320, 240), model.K, model.distortion, R_board, t_board, holder.board_size_mm)
    np.testing.assert_allclose(camera.R, model.R, atol=1e-12)
    np.testing.assert_allclose(camera.t, model.t, atol=1e-12)


def test_directions():
    model = dome_cameras(dome1_geometry(), from_theta_phi(30, 90)[None], width=320, height=240)[0]
    grid = TexelGrid(20, 20, 2.0)
    views = view_directions(_camera(model), grid)
    np.testing.assert_allclose(np.linalg.norm(views, axis=-1), 1)
    centre_view = views[9:11, 9:11].mean(axis=(0, 1))
    assert np.degrees(np.arccos(centre_view @ from_theta_phi(30, 90))) < 0.5
    lights = light_directions(grid, position_m=[0, 0, 1.0])
    assert lights[0, 0, 0] > 0 and lights[-1, -1, 0] < 0  # towards the centre from either corner
    with pytest.raises(InputError):
        light_directions(grid)


def test_photo_size_must_match_the_camera():
    model = dome_cameras(dome1_geometry(), from_theta_phi(0, 0)[None], width=64, height=48)[0]
    with pytest.raises(InputError, match="does not match"):
        rectify(np.ones((50, 64, 3)), _camera(model), TexelGrid(4, 4, 1.0))


def test_the_footprint_keeps_neighbouring_texels_out(rng, monkeypatch):
    """Texels of independent random colours, about 5 px each: the inset sub-samples read each texel alone."""
    import reprojection.rectify as rectify_module

    holder = SampleHolder(sample_size_mm=(24.0, 24.0), squares=(8, 8), square_mm=5.0, marker_mm=3.75)
    model = dome_cameras(dome1_geometry(), from_theta_phi(0, 0)[None], width=320, height=240, holder=holder)[0]
    texture = (0.2 + 0.6 * rng.random((24, 24, 3))).astype(np.float32)
    image = render_scene(model, holder, texture, from_theta_phi(0, 0), supersample=4)
    grid = TexelGrid(24, 24, 1.0)
    errors = {}
    for inset_px in (0.0, rectify_module.FOOTPRINT_INSET_PX):
        monkeypatch.setattr(rectify_module, "FOOTPRINT_INSET_PX", inset_px)
        values = rectify(image, _camera(model), grid).values
        errors[inset_px] = np.sqrt(np.mean((values - texture) ** 2)) / texture.mean()
    print(
        f"random texels at {rectify_module.pixels_per_texel(_camera(model), grid):.1f} px per texel: relative "
        f"RMS error {errors[0.0]:.4f} over the whole texel, {errors[rectify_module.FOOTPRINT_INSET_PX]:.4f} inset"
    )
    assert errors[rectify_module.FOOTPRINT_INSET_PX] < min(INSET_RTOL, 0.5 * errors[0.0])


@pytest.mark.parametrize("coefficients", [4, 5, 8, 12, 14])
def test_projection_equals_opencvs_for_every_distortion_model(coefficients):
    import cv2

    rng = np.random.default_rng(coefficients)
    for _ in range(5):
        R, _ = cv2.Rodrigues(rng.normal(0, 0.4, 3))
        K = np.array([[rng.uniform(500, 4000), rng.uniform(-2, 2), rng.uniform(200, 1500)], [0, 0, 0], [0, 0, 1]])
        K[1, 1:] = K[0, 0] * rng.uniform(0.95, 1.05), rng.uniform(200, 1100)
        distortion = rng.normal(0, 0.05, coefficients)
        camera = PinholeCamera((1600, 1200), K, distortion, R, np.array([0.01, -0.02, rng.uniform(0.3, 1.0)]))
        points = rng.uniform(-0.1, 0.1, (20, 20, 3))
        uv = camera.project(points)
        assert uv.shape == (20, 20, 2)
        np.testing.assert_allclose(uv, camera.project_reference(points), rtol=0, atol=PROJECT_TOLERANCE_PX)
    # a point in the camera's own plane (depth exactly 0): OpenCV takes its z as 1
    level = PinholeCamera((1600, 1200), K, distortion, np.eye(3), np.array([0.0, 0.0, 0.5]))
    point = np.array([0.01, 0.02, -0.5])
    np.testing.assert_allclose(level.project(point), level.project_reference(point), atol=PROJECT_TOLERANCE_PX)
