"""The Mitsuba 3 BSDF plugin (scalar_rgb): on a plane it equals our renderer; sphere and cloth render."""

import numpy as np
import pytest

from acquisition.measurement import Region
from synthesis.btf import CompressedBTF
from synthesis.compress import compress
from synthesis.render import render_flat
from tests.cli_helpers import assert_one_line_error, run_json

mitsuba_bsdf = pytest.importorskip("synthesis.mitsuba_bsdf")
pytest.importorskip("mitsuba", reason="mitsuba is not installed (pip install mitsuba); Mitsuba checks skipped")

#: The issue's bound for the plane under a directional light at a sampled pair.
PLANE_RTOL = 0.02
#: Five sampled (view, light) index pairs of dome1-13: the pole, and views and lights on the 30-degree ring.
PAIRS = [(0, 0), (0, 5), (3, 7), (12, 1), (6, 6)]


@pytest.fixture(scope="module")
def small_btf(wood_measurement, tmp_path_factory):
    """A 24 x 32 texel corner of the wood fixture, k = 8: small, so that Python-per-sample rendering is quick."""
    path = tmp_path_factory.mktemp("mitsuba") / "wood-small.btf"
    compress(wood_measurement, path, components=8, region=Region(0, 0, 32, 24), progress=False)
    return CompressedBTF(path)


def relative_rms(image, reference):
    image, reference = np.asarray(image, np.float64), np.asarray(reference, np.float64)
    return float(np.sqrt(((image - reference) ** 2).sum() / (reference**2).sum()))


def test_the_plane_equals_our_render_at_five_sampled_pairs(small_btf):
    for v, l in PAIRS:
        view, light = small_btf.view_dirs[v], small_btf.light_dirs[l]
        image = mitsuba_bsdf.render_mitsuba(
            small_btf.path, "plane", view, light, width=small_btf.width, height=small_btf.height
        )
        assert image.shape == (small_btf.height, small_btf.width, 3)
        assert relative_rms(image, render_flat(small_btf, view, light)) <= PLANE_RTOL, (v, l)


def test_between_samples_the_plugin_interpolates_as_our_renderer(small_btf):
    view, light = np.array([0.2, -0.1, 0.97]), np.array([-0.3, 0.25, 0.9])
    view, light = view / np.linalg.norm(view), light / np.linalg.norm(light)
    image = mitsuba_bsdf.render_mitsuba(small_btf.path, "plane", view, light, width=32, height=24)
    assert relative_rms(image, render_flat(small_btf, view, light)) <= PLANE_RTOL


@pytest.mark.parametrize("scene", ["sphere", "cloth"])
def test_sphere_and_cloth_render(small_btf, tmp_path, scene):
    view, light = small_btf.view_dirs[3], small_btf.light_dirs[8]
    image = mitsuba_bsdf.render_mitsuba(
        small_btf.path, scene, view, light, width=24, height=24, tiles_per_uv=2, work_dir=tmp_path
    )
    assert image.shape == (24, 24, 3) and np.isfinite(image).all()
    lit = (image.sum(axis=-1) > 0).mean()
    assert 0.1 < lit < 1.0, lit  # the object is lit and there is background (or shadow) around it


def test_the_render_command_with_mitsuba(small_btf, tmp_path, capsys):
    out = run_json(
        capsys,
        "render",
        small_btf.path,
        "--renderer",
        "mitsuba",
        "--scene",
        "sphere",
        "--size",
        "16x12",
        "--view",
        "30,15",
        "--light",
        "30,135",
        "--out",
        tmp_path / "s.png",
    )
    assert out["size"] == [16, 12] and out["renderer"] == "mitsuba" and (tmp_path / "s.png").stat().st_size > 0
    assert_one_line_error(
        capsys,
        "render",
        small_btf.path,
        "--renderer",
        "mitsuba",
        "--scene",
        "teapot",
        "--out",
        tmp_path / "t.png",
        match="unknown --scene 'teapot'",
    )
    assert_one_line_error(
        capsys, "render", small_btf.path, "--scene", "sphere", "--out", tmp_path / "t.png", match="--renderer mitsuba"
    )


def test_a_bad_scene_file_is_one_line_naming_it_and_the_parsers_reason(small_btf, tmp_path, capsys):
    args = ("render", small_btf.path, "--renderer", "mitsuba", "--out", tmp_path / "s.png")
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><bogus/>')
    assert_one_line_error(capsys, *args, "--scene", bad, match=f"Mitsuba scene {bad}: Start-end tags mismatch")
    bad.write_text('<scene version="3.0.0"><bogus/></scene>')
    assert_one_line_error(capsys, *args, "--scene", bad, match="unsupported XML element: <bogus>")
    bad.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    assert_one_line_error(capsys, *args, "--scene", bad, match="never uses $btf")
    assert not (tmp_path / "s.png").exists()


def test_uv_coordinates_map_to_texels_with_v_up_and_repeats(small_btf):
    lookup = mitsuba_bsdf.BTFLookup(small_btf.path, tiles_per_uv=2.0)
    h, w = small_btf.height, small_btf.width
    assert lookup.texel(0.0, 0.999) == (0, 0)  # v up: the top of UV space is our row 0
    assert lookup.texel(0.499, 0.501) == (h - 1, w - 1)  # two tiles per UV unit: the first tile ends mid-way
    assert lookup.texel(0.5, 0.5) == (0, 0)
