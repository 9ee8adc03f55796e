"""The simulated camera: geometry, rendering against a numpy reference, the sensor model and its DNGs."""

import cv2
import numpy as np
import pytest
import rawpy

from acquisition.dng import write_dng
from acquisition.raw import check_raw, decode_linear
from btfcore.directions import dome1_geometry, from_theta_phi, sampling
from btfcore.errors import DataError, FormatError, InputError
from simulators.camera import (
    FRAME_FILL,
    CameraModel,
    SampleHolder,
    SensorModel,
    SimulatedCamera,
    dome_cameras,
    expose,
    look_at_camera,
    render_scene,
)
from simulators.materials import LIGHT_IRRADIANCE

#: Scene rendering's interpolated undistortion, reprojected, against the pixels it stands for.
LATTICE_TOL_PX = 1e-4

#: Pixel round trip undistort -> plane -> projectPoints.
ROUND_TRIP_PX = 1e-6
#: Renderer against the numpy reference on the sample: cv2.remap interpolates with 1/32-texel weights.
REMAP_TOLERANCE = 2e-3
#: Pixels this close (in texels) to a texel edge are left out of the exact comparison.
NEAREST_MARGIN = 0.01
#: ChArUco corners found by OpenCV in a rendered image against their projection: mean offset and RMS, pixels.
CORNER_BIAS_PX = 0.1
CORNER_RMS_PX = 0.35
#: Decoded DNG against the simulator's noise-free signal: z-scores of the mean over a patch of sites.
MEAN_Z_LIMIT = 4.0
#: The compiled renderer against its numpy reference, radiance (values up to about 1): float32 rounding only.
RENDER_METHODS_ATOL = 1e-6
#: Memory a shot may allocate (numpy, traced), in output images: no supersampled frame.
SHOT_MEMORY_IMAGES = 2.0

DOME = dome1_geometry()


def _camera(theta, phi, width=240, height=180, focal_px=900.0, **kw):
    return look_at_camera(
        DOME.radius_m * from_theta_phi(theta, phi), width=width, height=height, focal_px=focal_px, **kw
    )


def _smooth_texture(rng, shape=(48, 48)):
    """Radiance varying by at most ~0.05 between neighbouring texels, so lookups compare tightly."""
    small = rng.uniform(0.1, 0.9, (shape[0] // 8 + 2, shape[1] // 8 + 2, 3)).astype(np.float32)
    return cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC).clip(0.05, None)


def test_pole_camera_sees_the_texel_grid_as_stored():
    cam = _camera(0.0, 0.0)
    np.testing.assert_allclose(cam.centre, [0, 0, DOME.radius_m], atol=1e-12)
    centre, right, up = cam.project([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    np.testing.assert_allclose(centre, [(240 - 1) / 2, (180 - 1) / 2], atol=1e-9)
    assert right[0] > centre[0] + 5 and abs(right[1] - centre[1]) < 0.2
    assert up[1] < centre[1] - 5 and abs(up[0] - centre[0]) < 0.2
    # Stable near the pole: a camera a hundredth of a degree off looks almost the same way.
    for phi in (0.0, 90.0, 180.0, 270.0):
        assert np.allclose(_camera(0.01, phi).R, cam.R, atol=1e-3)


def test_optical_axis_goes_through_the_target_and_rays_round_trip(rng):
    for theta, phi in [(30.0, 15.0), (60.0, 90.0), (75.0, 247.5)]:
        cam = _camera(theta, phi)
        target = cam.project([[0.0, 0.0, 0.0]])[0]
        np.testing.assert_allclose(target, [119.5, 89.5], atol=1e-9)
        pixels = rng.uniform([0, 0], [240, 180], (200, 2))
        points = cam.plane_points(pixels)
        assert np.allclose(points[:, 2], 0.0, atol=1e-12)
        np.testing.assert_allclose(cam.project(points), pixels, atol=ROUND_TRIP_PX)
    horizon = _camera(90.0, 90.0)  # axis along y: the fallback "up" keeps the frame well defined
    assert np.all(np.isfinite(horizon.R)) and np.linalg.det(horizon.R) == pytest.approx(1.0)


def test_dome_cameras_keep_the_whole_board_in_every_frame():
    holder = SampleHolder()
    views = sampling("dome1-37").directions
    cams = dome_cameras(DOME, views, width=320, height=240, holder=holder)
    assert len(cams) == 37 and len({c.K[0, 0] for c in cams}) == 1
    fill = []
    for cam, v in zip(cams, views):
        np.testing.assert_allclose(cam.centre, DOME.radius_m * v, atol=1e-12)
        uv = cam.project(holder.board_corners_world())
        assert np.all((uv >= 0) & (uv <= [319, 239]))
        fill.append(max(np.ptp(uv[:, 0]) / 320, np.ptp(uv[:, 1]) / 240))
    assert max(fill) > 0.8 * FRAME_FILL


def _undistort_reference(cam, uv):
    """Normalized coordinates of distorted pixels by fixed-point iteration of the OpenCV model."""
    k1, k2, p1, p2, k3 = cam.distortion
    xd = (uv[:, 0] - cam.K[0, 2]) / cam.K[0, 0]
    yd = (uv[:, 1] - cam.K[1, 2]) / cam.K[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
        y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
    return x, y


def test_render_matches_a_numpy_reference_on_sample_and_background(rng):
    holder = SampleHolder()
    texture = _smooth_texture(rng)
    light = from_theta_phi(30.0, 45.0)
    for theta, phi in [(0.0, 0.0), (45.0, 30.0)]:
        cam = _camera(theta, phi, focal_px=700.0)
        image = render_scene(cam, holder, texture, light, supersample=1)
        vv, uu = np.mgrid[0 : cam.height, 0 : cam.width]
        x, y = _undistort_reference(cam, np.column_stack([uu.ravel(), vv.ravel()]).astype(np.float64))
        ray = np.column_stack([x, y, np.ones_like(x)]) @ cam.R
        s = -cam.centre[2] / ray[:, 2]
        hit = cam.centre + s[:, None] * ray
        x_mm, y_mm = (
            (hit[:, 0] * 1000).reshape(cam.height, cam.width),
            (hit[:, 1] * 1000).reshape(cam.height, cam.width),
        )
        sw, sh = holder.sample_size_mm
        col = (x_mm + sw / 2) * texture.shape[1] / sw - 0.5
        row = (sh / 2 - y_mm) * texture.shape[0] / sh - 0.5
        inside = (np.abs(x_mm) < sw / 2 - 0.01) & (np.abs(y_mm) < sh / 2 - 0.01)
        expected = texture[
            np.clip(np.rint(row).astype(int), 0, texture.shape[0] - 1),
            np.clip(np.rint(col).astype(int), 0, texture.shape[1] - 1),
        ]
        # Texels are areas of constant radiance; away from texel edges (where float rounding may pick the
        # neighbour) a pixel shows its texel's value exactly.
        clear = inside & (np.abs(col % 1 - 0.5) > NEAREST_MARGIN) & (np.abs(row % 1 - 0.5) > NEAREST_MARGIN)
        assert clear.sum() > 1000
        assert np.max(np.abs(image[clear] - expected[clear])) < REMAP_TOLERANCE
        bw, bh = holder.board_size_mm
        outside = (np.abs(x_mm) > bw / 2 + 0.01) | (np.abs(y_mm) > bh / 2 + 0.01)
        background = holder.background_albedo * LIGHT_IRRADIANCE / np.pi * light[2]
        assert outside.sum() > 1000
        np.testing.assert_allclose(image[outside], background, rtol=1e-6)
        board = ~inside & ~outside & (np.abs(x_mm) < bw / 2 - 0.01) & (np.abs(y_mm) < bh / 2 - 0.01)
        lo, hi = (a * light[2] for a in (holder.board_black, holder.board_white))
        assert np.all((image[board] >= lo - 1e-6) & (image[board] <= hi + 1e-6))


@pytest.mark.parametrize("supersample", [1, 3])
def test_compiled_renderer_matches_the_numpy_reference(rng, supersample):
    """Random poses, textures, distant and point lights: the numba pass and the banded numpy reference agree."""
    holder = SampleHolder(sample_size_mm=(30.0, 40.0), background_albedo=rng.uniform(0.1, 0.5))
    for _ in range(3):
        theta, phi = rng.uniform(0.0, 70.0), rng.uniform(0.0, 360.0)
        cam = _camera(theta, phi, width=160, height=120, focal_px=rng.uniform(350.0, 600.0))
        texture = rng.uniform(0.0, 1.0, (int(rng.integers(5, 60)), int(rng.integers(5, 60)), 3)).astype(np.float32)
        light_dir = from_theta_phi(rng.uniform(0.0, 80.0), rng.uniform(0.0, 360.0))
        light_pos = np.append(rng.uniform(-0.2, 0.2, 2), rng.uniform(0.1, 0.4))
        for light in ({"light_dir": light_dir}, {"light_pos_m": light_pos}):
            compiled = render_scene(cam, holder, texture, supersample=supersample, **light)
            reference = render_scene(cam, holder, texture, supersample=supersample, method="numpy", **light)
            assert compiled.dtype == np.float32 and compiled.shape == (120, 160, 3)
            assert (compiled > 0).mean() > 0.5  # the scene is in the frame
            np.testing.assert_allclose(compiled, reference, rtol=0, atol=RENDER_METHODS_ATOL)
    with pytest.raises(InputError, match="render method"):
        render_scene(cam, holder, texture, light_dir, method="opencl")


def test_a_shot_allocates_about_its_output_image_whatever_the_supersampling(rng):
    """16 supersamples per pixel: the old renderer kept some 100 bytes per supersample; this one the image."""
    import tracemalloc

    holder = SampleHolder()
    model = _camera(20.0, 40.0, width=400, height=300, focal_px=1200.0)
    camera = SimulatedCamera("cam000", model, SensorModel(), holder, supersample=4)
    texture = rng.uniform(0.0, 1.0, (48, 48, 3)).astype(np.float32)
    camera.render(texture, (0.0, 0.0, 1.0))  # the lens's lattice, once
    tracemalloc.start()
    try:
        image = camera.render(texture, from_theta_phi(30.0, 10.0))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert image.shape == (300, 400, 3) and image.max() > 0
    assert peak <= SHOT_MEMORY_IMAGES * image.nbytes


def test_supersampling_is_a_box_filter_over_subpixels(rng):
    holder = SampleHolder()
    cam = _camera(30.0, 15.0)
    texture = rng.uniform(0.1, 1.0, (48, 48, 3)).astype(np.float32)
    image = render_scene(cam, holder, texture, (0, 0, 1), supersample=2)
    fine_camera = CameraModel(
        480, 360, cam.K * [[2], [2], [1]] + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]], cam.distortion, cam.R, cam.t
    )
    fine = render_scene(fine_camera, holder, texture, (0, 0, 1), supersample=1)
    np.testing.assert_allclose(image, fine.reshape(180, 2, 240, 2, 3).mean(axis=(1, 3)), atol=1e-5)


def test_charuco_corners_are_found_where_the_camera_projects_them(tmp_path, rng):
    holder = SampleHolder()
    board = holder.cv2_board()
    detector = cv2.aruco.CharucoDetector(board)
    rot, shift = holder.board_to_world()
    corners_world = board.getChessboardCorners() @ rot.T + shift
    texture = _smooth_texture(rng)
    sensor = SensorModel()
    views = [from_theta_phi(0.0, 0.0), from_theta_phi(30.0, 75.0), from_theta_phi(60.0, 210.0)]
    for i, cam in enumerate(dome_cameras(DOME, views, width=640, height=480, holder=holder)):
        shot = tmp_path / f"v{i}.dng"
        SimulatedCamera(f"cam{i}", cam, sensor, holder).capture(texture, (0, 0, 1), 1 / 60, shot, rng)
        linear = decode_linear(shot).rgb
        gray = cv2.cvtColor(linear, cv2.COLOR_RGB2GRAY)
        found, ids, _, _ = detector.detectBoard(np.clip(255 * gray / gray.max(), 0, 255).astype(np.uint8))
        assert ids is not None and len(ids) >= 12
        error = found.reshape(-1, 2) - cam.project(corners_world[ids.ravel()])
        assert np.all(np.abs(error.mean(axis=0)) < CORNER_BIAS_PX)
        assert np.sqrt(np.mean(np.sum(error**2, axis=1))) < CORNER_RMS_PX


def test_board_frame_is_documented_relative_to_the_sample():
    holder = SampleHolder(sample_size_mm=(30.0, 20.0), squares=(7, 6), square_mm=6.0, marker_mm=4.5)
    rot, shift = holder.board_to_world()
    first = holder.cv2_board().getChessboardCorners()[0]  # one square in from the top-left board corner
    np.testing.assert_allclose(rot @ first + shift, [-0.021 + 0.006, 0.018 - 0.006, 0.0], atol=1e-12)
    albedo = holder.board_image(10.0)
    assert albedo.shape == (360, 420)
    assert albedo[5, 5] == pytest.approx(holder.board_black)  # the top-left (-x, +y) square is black
    with pytest.raises(InputError, match="ring of squares"):
        SampleHolder(sample_size_mm=(70.0, 40.0))
    with pytest.raises(InputError, match="dictionary"):
        SampleHolder(dictionary="DICT_9X9_1")


def test_point_light_falls_off_with_the_inverse_square_and_cosine():
    holder = SampleHolder(background_albedo=1.0)
    cam = _camera(0.0, 0.0, focal_px=150.0)
    light = np.array([0.0, 0.3, 0.4])
    image = render_scene(cam, holder, np.ones((8, 8, 3), np.float32), light_pos_m=light, supersample=1)
    distant = render_scene(cam, holder, np.ones((8, 8, 3), np.float32), light / np.linalg.norm(light), supersample=1)
    corner = np.array([[3.0, 3.0]])
    point = cam.plane_points(corner)[0]
    to_light = light - point
    r2 = to_light @ to_light
    expected = (to_light[2] / np.sqrt(r2)) * (light @ light) / r2 * LIGHT_IRRADIANCE / np.pi
    assert image[3, 3, 0] == pytest.approx(expected, rel=1e-5)
    assert distant[3, 3, 0] == pytest.approx(LIGHT_IRRADIANCE / np.pi * 0.8, rel=1e-6)
    with pytest.raises(InputError, match="exactly one"):
        render_scene(cam, holder, np.ones((8, 8, 3), np.float32))
    with pytest.raises(DataError, match="negative"):
        render_scene(cam, holder, -np.ones((8, 8, 3), np.float32), (0, 0, 1))


def test_sensor_noise_black_level_and_clipping(rng):
    sensor = SensorModel(vignetting=0.0)
    gain = sensor.gain_dn_per_e
    dark = expose(np.zeros((200, 200, 3), np.float32), 0.01, sensor, rng).astype(np.float64)
    assert dark.mean() == pytest.approx(sensor.black_level, abs=0.1)
    assert dark.std() == pytest.approx(np.sqrt((sensor.read_noise_e * gain) ** 2 + 1 / 12), rel=0.03)
    level = 0.25
    radiance = np.float32(level * sensor.full_well_e / (sensor.sensitivity * 0.01))
    flat = expose(np.full((200, 200, 3), radiance), 0.01, sensor, rng).astype(np.float64)
    electrons = level * sensor.full_well_e
    assert flat.mean() == pytest.approx(sensor.black_level + electrons * gain, rel=2e-4)
    assert flat.var() == pytest.approx(electrons * gain**2 + (sensor.read_noise_e * gain) ** 2 + 1 / 12, rel=0.03)
    # 100 electrons: shot noise still well above the read noise
    dim = expose(np.full((200, 200, 3), radiance / 50), 0.01, sensor, rng).astype(np.float64)
    assert dim.mean() == pytest.approx(sensor.black_level + electrons / 50 * gain, rel=2e-4)
    assert dim.var() == pytest.approx(electrons / 50 * gain**2 + (sensor.read_noise_e * gain) ** 2 + 1 / 12, rel=0.03)
    bright = expose(np.full((20, 20, 3), 100 * radiance), 0.01, sensor, rng)
    assert np.all(bright == sensor.white_level)
    with pytest.raises(InputError, match="even"):
        expose(np.zeros((5, 6, 3), np.float32), 0.01, sensor, rng)


def test_vignetting_falls_to_the_given_level_at_the_corners():
    sensor = SensorModel(vignetting=0.3)
    v = sensor.vignetting_map(180, 240)
    assert v[0, 0] == pytest.approx(0.7, rel=1e-6) and v[-1, -1] == pytest.approx(0.7, rel=1e-6)
    assert v[89:91, 119:121].min() > 0.9999 and np.all(np.diff(v[90, 120:]) < 0)


def test_dng_of_a_shot_decodes_to_the_simulated_linear_values(tmp_path, rng):
    holder = SampleHolder()
    sensor = SensorModel()
    cam = _camera(30.0, 15.0, focal_px=1100.0)
    texture = _smooth_texture(rng)
    camera = SimulatedCamera("cam003", cam, sensor, holder)
    path = tmp_path / "shot.dng"
    exposure = 1 / 60
    camera.capture(texture, from_theta_phi(23.5, 30.0), exposure, path, rng)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.dng"]  # no temporary left behind
    expected = sensor.normalized_signal(camera.render(texture, from_theta_phi(23.5, 30.0)), exposure)
    decoded = decode_linear(path)
    assert decoded.exposure_s == pytest.approx(exposure, rel=1e-12)
    assert decoded.camera == "btfdome simulated camera cam003"
    assert (decoded.black_level, decoded.white_level) == (sensor.black_level, sensor.white_level)
    with rawpy.imread(str(path)) as raw:
        colours = np.array([0, 1, 2, 1])[raw.raw_colors_visible]
    at_sites = lambda img: np.take_along_axis(img, colours[..., None], axis=2)[..., 0]
    got, want = at_sites(decoded.rgb).astype(np.float64), at_sites(expected).astype(np.float64)
    fw, white = sensor.full_well_e, sensor.white_level - sensor.black_level
    sigma = np.sqrt(want / fw + (sensor.read_noise_e / fw) ** 2 + 1 / (12 * white**2))
    z = (got - want) / sigma
    usable = (want > 0.01) & (want < 0.95)
    assert usable.sum() > 10000
    # Per-site errors look like the noise model says (unit variance), and the mean shows no bias.
    assert np.std(z[usable]) == pytest.approx(1.0, abs=0.05)
    assert abs(np.mean(z[usable])) * np.sqrt(usable.sum()) < MEAN_Z_LIMIT


def test_truncated_shot_is_caught_by_the_hot_folder_check(tmp_path, rng):
    cam = _camera(0.0, 0.0)
    camera = SimulatedCamera("cam000", cam, SensorModel(), SampleHolder())
    path = tmp_path / "IMG_00001.dng"
    camera.capture(np.full((16, 16, 3), 0.3, np.float32), (0, 0, 1), 1 / 30, path, rng)
    check_raw(path)
    with rawpy.imread(str(path)) as raw:
        assert raw.raw_image_visible.shape == (180, 240)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="IMG_00001.dng.*truncated"):
        check_raw(path)


def test_write_dng_keeps_the_mosaic_exactly_and_refuses_bad_input(tmp_path, rng):
    mosaic = rng.integers(0, 16384, (24, 32)).astype(np.uint16)
    path = tmp_path / "a.dng"
    write_dng(path, mosaic, cfa="GBRG", black_level=600, white_level=16383, exposure_s=2.5)
    with rawpy.imread(str(path)) as raw:
        np.testing.assert_array_equal(raw.raw_image_visible, mosaic)
        assert raw.black_level_per_channel == [600] * 4 and raw.white_level == 16383
        assert raw.other.shutter_speed == pytest.approx(2.5)
    with pytest.raises(InputError, match="already exists"):
        write_dng(path, mosaic, black_level=600, white_level=16383, exposure_s=1.0)
    for bad, message in [
        (dict(mosaic=mosaic[:, :31]), "even"),
        (dict(mosaic=mosaic.astype(np.int32)), "uint16"),
        (dict(cfa="RGBW"), "CFA"),
        (dict(black_level=20000), "black level"),
        (dict(exposure_s=0.0), "exposure"),
    ]:
        args = dict(mosaic=mosaic, cfa="RGGB", black_level=600, white_level=16383, exposure_s=1.0) | bad
        with pytest.raises(InputError, match=message):
            write_dng(tmp_path / "b.dng", args.pop("mosaic"), **args)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.dng"]


def test_lattice_plane_points_match_the_exact_ones():
    """The interpolated undistortion of scene rendering against per-pixel undistortion, in pixels."""
    cam = dome_cameras(dome1_geometry(), from_theta_phi(np.array([40.0]), np.array([30.0])), width=300, height=200)[0]
    us, vs = np.arange(-0.25, 300, 0.5), np.arange(-0.25, 200, 0.5)
    lattice = cam.lattice_plane_points(us, vs)
    uu, vv = np.meshgrid(us, vs)
    exact = cam.plane_points(np.column_stack([uu.ravel(), vv.ravel()])).reshape(lattice.shape)
    back = cam.project(lattice.reshape(-1, 3)).reshape(lattice.shape[:2] + (2,))
    print(f"lattice undistortion: worst reprojection {np.abs(back - np.stack([uu, vv], axis=-1)).max():.1e} px")
    assert np.abs(back - np.stack([uu, vv], axis=-1)).max() < LATTICE_TOL_PX
    np.testing.assert_array_equal(np.isnan(lattice), np.isnan(exact))
