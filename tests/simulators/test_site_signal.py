"""`simulators.camera.site_signal`: each Bayer site takes its colour's radiance, times sensitivity and vignetting."""

import numpy as np
import pytest

from acquisition.dng import CFA_PATTERNS
from simulators.camera import SensorModel, site_signal


@pytest.mark.parametrize("cfa", sorted(CFA_PATTERNS))
def test_each_site_takes_the_radiance_of_its_colour(cfa, rng):
    sensor = SensorModel(cfa=cfa)
    image = rng.uniform(0, 1, (6, 8, 3)).astype(np.float32)
    site = site_signal(image, sensor)
    colour = np.tile(np.array(CFA_PATTERNS[cfa]).reshape(2, 2), (3, 4))
    expected = np.take_along_axis(image, colour[..., None], axis=2)[..., 0] * np.float32(sensor.sensitivity)
    expected *= sensor.vignetting_map(6, 8)
    assert site.dtype == np.float32 and np.array_equal(site, expected)
