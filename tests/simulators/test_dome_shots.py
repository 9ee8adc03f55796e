"""The simulated dome's photographs: each camera renders a light's scene once for all its brackets."""

import numpy as np
import pytest
import rawpy

from simulators.dome import RenderedShots

CAMERA_SIZE = (96, 72)


@pytest.fixture(scope="module")
def measurement(tmp_path_factory):
    from btfcore.directions import sampling
    from simulators.materials import render_measurement

    path = tmp_path_factory.mktemp("shots") / "wood.zarr"
    dirs = sampling("dome1-13").directions
    render_measurement("wood", (16, 16), dirs, dirs, path, seed=3, progress=False)
    return path


def _mosaic(path):
    with rawpy.imread(str(path)) as raw:
        return raw.raw_image_visible.copy()


def _shot(source, camera, light, exposure_us, path, seed):
    assert source.write(camera, light, exposure_us, path, np.random.default_rng(seed))
    return _mosaic(path)


def test_brackets_reuse_the_rendered_scene_and_equal_a_fresh_render(measurement, tmp_path):
    """A second bracket, and a shot after another light, are the files a fresh source writes for them."""
    cached = RenderedShots(measurement, camera_size=CAMERA_SIZE)
    first = _shot(cached, 2, 5, 10000, tmp_path / "a.dng", 1)
    second = _shot(cached, 2, 5, 20000, tmp_path / "b.dng", 2)
    other_light = _shot(cached, 2, 6, 20000, tmp_path / "c.dng", 3)
    back = _shot(cached, 2, 5, 20000, tmp_path / "d.dng", 2)
    for i, (mosaic, (light, exposure_us, seed)) in enumerate(
        zip((first, second, other_light, back), ((5, 10000, 1), (5, 20000, 2), (6, 20000, 3), (5, 20000, 2)))
    ):
        fresh = RenderedShots(measurement, camera_size=CAMERA_SIZE)
        np.testing.assert_array_equal(mosaic, _shot(fresh, 2, light, exposure_us, tmp_path / f"fresh{i}.dng", seed))
    assert not np.array_equal(second, other_light)
    # twice the exposure: about twice the signal above the black level (the same scene, not another one)
    black = 512
    ratio = (second.astype(float) - black).mean() / (first.astype(float) - black).mean()
    assert ratio == pytest.approx(2.0, rel=0.02)
