"""The report's pictures: the constraint photos beside the result rendered at their nominal pairs."""

import numpy as np
import pytest

from pipeline.report import MIN_RENDER_PX, RENDER_PAIRS, constraint_comparison, relative_difference, render_comparison
from synthesis.constraints import extract_constraints

#: A source rendered at one of its own sampled directions is that image (interpolation weight 1), so the
#: photos extracted from it differ from it by float32 rounding only (the table prints to 0.1%).
SAME_PERCENT = 0.05
GAIN = 1.1


class _Scaled:
    """A source whose radiance is `gain` times another's."""

    def __init__(self, source, gain):
        self.source, self.gain = source, gain
        self.view_dirs, self.light_dirs = source.view_dirs, source.light_dirs
        self.width, self.height = source.width, source.height

    def image(self, view, light):
        return self.gain * np.asarray(self.source.image(view, light))


def _percent(text):
    return float(text.rstrip("%"))


@pytest.mark.parametrize("kind", ["random10", "mean"])
def test_the_result_that_reproduces_its_photos_shows_no_difference(wood_measurement, kind):
    photos = extract_constraints(wood_measurement, kind, seed=0, progress=False)
    figure, rows = constraint_comparison(wood_measurement, photos)
    assert len(rows) == len(photos.constraints) and figure.dtype == np.uint8
    assert all(_percent(row[3]) < SAME_PERCENT for row in rows)
    _, rows = constraint_comparison(_Scaled(wood_measurement, GAIN), photos)
    assert all(_percent(row[3]) == pytest.approx(100 * (GAIN - 1), abs=SAME_PERCENT) for row in rows)


def test_relative_difference_counts_the_valid_texels_only(rng):
    reference = rng.uniform(0.1, 1.0, (8, 9, 3)).astype(np.float32)
    image = reference.copy()
    mask = np.ones((8, 9), bool)
    mask[:, 0] = False
    image[:, 0] = 100.0  # outside the mask: does not count
    assert relative_difference(image, reference, mask) == 0
    image[1:, 1] = reference[1:, 1] * 2
    inside = reference[mask].astype(np.float64)
    expected = np.sqrt(np.mean((image[mask] - inside) ** 2)) / np.sqrt(np.mean(inside**2))
    assert relative_difference(image, reference, mask) == pytest.approx(expected, rel=1e-12)
    assert np.isnan(relative_difference(image, reference, np.zeros((8, 9), bool)))


def test_the_renders_put_the_sample_beside_the_result_at_the_same_texel_scale(wood_measurement):
    figure = render_comparison(wood_measurement, wood_measurement)
    zoom = max(1, MIN_RENDER_PX // wood_measurement.width)
    assert figure.shape[0] == len(RENDER_PAIRS) * wood_measurement.height * zoom + (len(RENDER_PAIRS) - 1) * 4
    assert figure.shape[1] == 2 * wood_measurement.width * zoom + 4
