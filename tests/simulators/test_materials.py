import numpy as np
import pytest

from acquisition.measurement import Measurement
from btfcore.directions import from_theta_phi
from btfcore.errors import InputError
from simulators.materials import DESIGN, FAMILIES, HELD_OUT, PHOTOS, MaterialRenderer, render_measurement, surface_maps

SIZE = (64, 64)
#: A texel counts as in cast shadow when its radiance is below this fraction of the shadow-free radiance.
SHADOWED_RATIO = 0.5
#: At a grazing light (75 degrees) at least this fraction of the sample must lie in cast shadow.
MIN_GRAZING_SHADOW_FRACTION = 0.05


@pytest.mark.parametrize("family", FAMILIES)
def test_maps_are_deterministic_from_the_seed(family):
    a, b, c = surface_maps(family, SIZE, 7), surface_maps(family, SIZE, 7), surface_maps(family, SIZE, 8)
    np.testing.assert_array_equal(a.height, b.height)
    np.testing.assert_array_equal(a.albedo, b.albedo)
    assert not np.array_equal(a.height, c.height)
    assert a.albedo.shape == SIZE + (3,) and a.albedo.min() >= 0 and a.albedo.max() <= 1


@pytest.mark.parametrize("family", FAMILIES)
def test_grazing_light_casts_visible_shadows(family):
    r = MaterialRenderer(surface_maps(family, SIZE, 1), noise=0.0)
    top = from_theta_phi(0, 0)
    for theta, lo, hi in [(75.0, MIN_GRAZING_SHADOW_FRACTION, 1.0), (0.0, 0.0, 0.0)]:
        light = from_theta_phi(theta, 30.0)
        lit = r.image(top, light, shadow=np.ones(SIZE, np.float32))
        shaded = r.image(top, light)
        fraction = np.mean(shaded.mean(axis=2) < SHADOWED_RATIO * lit.mean(axis=2))
        assert lo <= fraction <= hi, f"{family}: {fraction:.3f} of texels in cast shadow at theta {theta}"


@pytest.mark.parametrize("family", FAMILIES)
def test_oblique_views_show_parallax_and_masking(family):
    """ABRDFs are not BRDFs: at 60 degrees the camera sees displaced surface points."""
    r = MaterialRenderer(surface_maps(family, SIZE, 1), noise=0.0)
    cols, rows = r.view_map(from_theta_phi(60.0, 0.0))
    grid_rows, grid_cols = np.mgrid[0 : SIZE[0], 0 : SIZE[1]]
    shift = cols - grid_cols
    assert np.abs(rows - grid_rows).max() < 1e-4, "a view in the x-z plane shifts along columns only"
    assert shift.std() > 0.3, "the displacement varies with the height field"
    top_cols, _ = r.view_map(from_theta_phi(0.0, 0.0))
    np.testing.assert_array_equal(top_cols, grid_cols)


def test_noise_is_deterministic_and_relative():
    r = MaterialRenderer(surface_maps("wood", SIZE, 1), noise=0.01, seed=1)
    clean = MaterialRenderer(surface_maps("wood", SIZE, 1), noise=0.0)
    v, l = from_theta_phi(30, 15), from_theta_phi(30, 195)
    a, b = r.image(v, l, noise_key=(1, 2)), r.image(v, l, noise_key=(1, 2))
    np.testing.assert_array_equal(a, b)
    ratio = a / np.maximum(clean.image(v, l), 1e-6)
    assert 0.005 < np.std(ratio[clean.image(v, l) > 1e-3]) < 0.02


def test_unknown_family_and_tiny_sizes():
    with pytest.raises(InputError, match="wood"):
        surface_maps("marble", SIZE, 1)
    with pytest.raises(InputError, match="too small"):
        surface_maps("wood", (4, 4), 1)


def test_render_measurement_writes_every_image(tmp_path, dome13):
    path = render_measurement("carpet", (24, 32), dome13[:3], dome13[:2], tmp_path / "c.zarr", seed=2, progress=False)
    m = Measurement(path)
    assert (m.n_views, m.n_lights, m.height, m.width) == (3, 2, 24, 32)
    r = MaterialRenderer(surface_maps("carpet", (24, 32), 2), seed=2)
    np.testing.assert_allclose(m.image(2, 1), r.image(dome13[2], dome13[1], noise_key=(2, 1)), rtol=1e-6)
    assert m.provenance["family"] == "carpet" and m.provenance["seed"] == 2


#: Gloss: with the light in the mirror direction of a 30-degree view, the brightest 1% of texels (facets
#: facing the half vector) are at least this many times brighter than with the light at 90 degrees azimuth.
MIN_GLOSS_RATIO = 3.0


@pytest.mark.parametrize("family", HELD_OUT)
def test_held_out_families_are_glossy_and_built_from_their_photograph(family):
    maps = surface_maps(family, SIZE, 1)
    r = MaterialRenderer(maps, noise=0.0)
    view = from_theta_phi(30.0, 0.0)
    mirror = r.image(view, from_theta_phi(30.0, 180.0)).mean(axis=2)
    side = r.image(view, from_theta_phi(30.0, 90.0)).mean(axis=2)
    ratio = np.percentile(mirror / np.maximum(side, 1e-6), 99)
    assert ratio > MIN_GLOSS_RATIO, f"{family}: highlights only {ratio:.2f} times brighter"
    assert family in PHOTOS and set(HELD_OUT).isdisjoint(DESIGN)
