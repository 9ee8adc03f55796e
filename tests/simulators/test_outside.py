"""The outside camera: poses off nominal, point light or flash, per-texel interpolated truth, DNG files."""

import json

import numpy as np
import pytest

from acquisition.measurement import Measurement
from acquisition.raw import decode_linear
from btfcore.directions import Sampling, sampling
from btfcore.errors import InputError
from calibration import geometric
from simulators.dome import holder_for
from simulators.materials import render_measurement
from simulators.outside import (
    offset_direction,
    outside_lens,
    photo_texture,
    photograph_board,
    photograph_large_sample,
)

SIZE = (24, 24)
CAMERA_SIZE = (320, 240)
#: The photos whose board is detected: at 320x240 the holder's markers are so small that the detection found
#: only 4 of the 6 corners it needs for two of three noise seeds (whatever the noise model); 480x360: 3 of 3.
BOARD_CAMERA_SIZE = (480, 360)
#: Angles are exact up to floating point (degrees).
ANGLE_TOL_DEG = 1e-6
#: Interpolated texture against the plain per-texel loop (float32 storage).
TEXTURE_RTOL = 1e-5


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    path = tmp_path_factory.mktemp("outside") / "truth.zarr"
    dirs = sampling("dome1-13").directions
    render_measurement("wood", SIZE, dirs, dirs, path, seed=1, progress=False)
    return Measurement(path)


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_offset_direction_keeps_its_angle(rng):
    for theta_dir in ([0, 0, 1], [0.5, 0, 0.866], [0.99, 0, 0.14]):
        d = offset_direction(theta_dir, 3.0, rng)
        assert abs(_angle(d, theta_dir) - 3.0) < ANGLE_TOL_DEG and d[2] > 0
        assert abs(np.linalg.norm(d) - 1) < 1e-12


def test_photo_texture_interpolates_the_truth(truth, rng):
    h, w = SIZE
    # at sampled directions it is the measured image itself
    v, l = 4, 9
    views = np.broadcast_to(truth.view_dirs[v], (h, w, 3))
    lights = np.broadcast_to(truth.light_dirs[l], (h, w, 3))
    np.testing.assert_allclose(photo_texture(truth, views, lights), truth.image(v, l), rtol=TEXTURE_RTOL)
    # between them: a plain loop over texels with the samplings' weights
    views = truth.view_dirs[rng.integers(0, 13, (h, w))] + rng.normal(0, 0.1, (h, w, 3)) * [1, 1, 0]
    lights = truth.light_dirs[rng.integers(0, 13, (h, w))] + rng.normal(0, 0.1, (h, w, 3)) * [1, 1, 0]
    views /= np.linalg.norm(views, axis=-1, keepdims=True)
    lights /= np.linalg.norm(lights, axis=-1, keepdims=True)
    got = photo_texture(truth, views, lights)
    vi, vw = Sampling.from_directions("v", truth.view_dirs).interpolation_weights(views)
    li, lw = Sampling.from_directions("l", truth.light_dirs).interpolation_weights(lights)
    radiance = np.asarray(truth.radiance[:], np.float64)
    for row, col in [(0, 0), (3, 17), (h - 1, w - 1), (12, 5)]:
        ref = sum(
            vw[row, col, a] * lw[row, col, b] * radiance[vi[row, col, a], li[row, col, b], row, col]
            for a in range(3)
            for b in range(3)
        )
        np.testing.assert_allclose(got[row, col], ref, rtol=TEXTURE_RTOL)


def test_photos_are_taken_off_nominal_with_a_point_light_or_a_flash(truth, tmp_path):
    pairs = [(0, 0), (3, 9), (truth.view_dirs[5], truth.light_dirs[0])]
    shots = photograph_large_sample(
        truth.path, tmp_path / "shots", pairs, camera_size=BOARD_CAMERA_SIZE, seed=2, offset_deg=4.0, progress=False
    )
    pitch = truth.texel_pitch_mm
    holder = holder_for((SIZE[1] * pitch, SIZE[0] * pitch))
    lens = outside_lens(holder, BOARD_CAMERA_SIZE)
    spec = geometric.board_spec("charuco", holder.squares, holder.square_mm, holder.marker_mm, holder.dictionary)
    index = json.loads((tmp_path / "shots" / "photos.json").read_text())
    assert [p["file"] for p in index["photos"]] == ["photo00.dng", "photo01.dng", "photo02.dng"]
    for shot, flash in zip(shots, (True, False, False)):
        centre = shot["camera"].centre
        assert abs(np.linalg.norm(centre) - lens.distance_m) < 1e-9
        assert abs(_angle(centre, shot["nominal_view"]) - 4.0) < ANGLE_TOL_DEG
        assert shot["flash"] == flash
        if flash:
            np.testing.assert_allclose(shot["light_pos_m"], centre)
        else:
            assert abs(_angle(shot["light_pos_m"], shot["nominal_light"]) - 4.0) < ANGLE_TOL_DEG
        raw = decode_linear(shot["path"])
        assert raw.rgb.shape == (BOARD_CAMERA_SIZE[1], BOARD_CAMERA_SIZE[0], 3)
        assert raw.saturated.mean() < 0.01  # auto exposure keeps the white squares below the white level
        assert len(geometric.detect_board(raw.rgb[..., ::-1], spec)) >= geometric.MIN_POINTS


def test_the_light_has_its_own_offset(truth, tmp_path):
    shots = photograph_large_sample(
        truth.path,
        tmp_path / "shots",
        [(3, 9)],
        camera_size=CAMERA_SIZE,
        seed=4,
        offset_deg=2.0,
        light_offset_deg=7.0,
        progress=False,
    )
    assert abs(_angle(shots[0]["camera"].centre, shots[0]["nominal_view"]) - 2.0) < ANGLE_TOL_DEG
    assert abs(_angle(shots[0]["light_pos_m"], shots[0]["nominal_light"]) - 7.0) < ANGLE_TOL_DEG
    assert json.loads((tmp_path / "shots" / "photos.json").read_text())["light_offset_deg"] == 7.0


def test_bad_requests_are_refused(truth, tmp_path):
    with pytest.raises(InputError, match="offset must be between"):
        photograph_large_sample(
            truth.path, tmp_path / "a", [(0, 0)], camera_size=CAMERA_SIZE, seed=0, offset_deg=45.0, progress=False
        )
    with pytest.raises(InputError, match="above the sample"):
        photograph_large_sample(
            truth.path, tmp_path / "b", [([1.0, 0, 0], [0, 0, 1.0])], camera_size=CAMERA_SIZE, seed=0, progress=False
        )
    with pytest.raises(InputError, match="light offset must be between"):
        photograph_large_sample(
            truth.path, tmp_path / "c", [(0, 0)], camera_size=CAMERA_SIZE, seed=0, light_offset_deg=-1.0, progress=False
        )
    assert not any((tmp_path / n).exists() for n in "abc")


def test_board_photos_show_the_board_in_every_pose(tmp_path):
    holder = holder_for((10.0, 10.0))
    paths = photograph_board(tmp_path / "boards", holder, camera_size=(640, 480), count=3, seed=1, progress=False)
    spec = geometric.board_spec("charuco", holder.squares, holder.square_mm, holder.marker_mm, holder.dictionary)
    for p in paths:
        assert len(geometric.detect_board(decode_linear(p).rgb[..., ::-1], spec)) >= geometric.MIN_POINTS
