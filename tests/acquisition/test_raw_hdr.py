"""RAW decoding (real Canon DNG and simulated DNGs) and the HDR merge of exposure brackets."""

from pathlib import Path

import numpy as np
import pytest
import rawpy

from acquisition.dng import write_dng
from acquisition.hdr import merge_brackets, merge_to_exr
from acquisition.raw import SATURATION_FRACTION, check_raw, decode_linear
from btfcore.errors import DataError, FormatError, InputError
from btfcore.images import read_exr, write_png
from simulators.camera import SensorModel, expose

REALDATA = Path(__file__).parents[2].parent / "shared" / "realdata"
COLORCHART = REALDATA / "raw" / "colorchart.dng"

#: LibRaw's 16-bit output against (raw - black) / (white - black): one output step plus rounding.
DECODE_TOLERANCE = 1.5 / 65535
#: The HDR merge of noise-free brackets against the true radiance (relative), as the issue asks.
HDR_RELATIVE_TOLERANCE = 0.01
#: Relative error of a patch mean (~2500 samples) of a noisy merge.
PATCH_MEAN_TOLERANCE = 0.005

BLACK, WHITE = 512, 16383


def _needs_realdata():
    if not COLORCHART.is_file():
        pytest.skip(f"real data not found at {COLORCHART} (the shared realdata folder is absent)")


def _dng(tmp_path, name, mosaic, exposure_s=0.01, **kw):
    path = tmp_path / name
    write_dng(
        path,
        mosaic.astype(np.uint16),
        black_level=kw.pop("black_level", BLACK),
        white_level=kw.pop("white_level", WHITE),
        exposure_s=exposure_s,
        **kw,
    )
    return path


def test_colorchart_decodes_linearly_with_its_black_and_white_levels():
    _needs_realdata()
    image = decode_linear(COLORCHART)
    assert image.black_level == 2056 and image.white_level == 15000
    assert image.camera == "Canon EOS Kiss X4"
    assert image.exposure_s is None  # the file's ExposureTime is 0/1000000
    with rawpy.imread(str(COLORCHART)) as raw:
        sites = raw.raw_image_visible.astype(np.float64)
        colours = raw.raw_colors_visible
    expected = np.clip((sites - 2056.0) / (15000.0 - 2056.0), 0.0, 1.0)
    assert image.rgb.shape == sites.shape + (3,) and image.rgb.dtype == np.float32
    channel_of_colour = np.array([0, 1, 2, 1])  # LibRaw's RGBG: the second green is colour 3
    decoded_at_sites = np.take_along_axis(image.rgb, channel_of_colour[colours][..., None], axis=2)[..., 0]
    assert np.max(np.abs(decoded_at_sites - expected)) < DECODE_TOLERANCE
    # The brightest patch stays below white: nothing is saturated, and nothing was stretched to 1.
    assert not image.saturated.any()
    assert image.rgb.max() == pytest.approx(expected.max(), abs=DECODE_TOLERANCE)


def test_colorchart_half_size_averages_each_2x2_block():
    _needs_realdata()
    image = decode_linear(COLORCHART, half_size=True)
    with rawpy.imread(str(COLORCHART)) as raw:
        sites = np.clip((raw.raw_image_visible.astype(np.float64) - 2056.0) / (15000.0 - 2056.0), 0, 1)
    red, green1, green2, blue = sites[0::2, 0::2], sites[0::2, 1::2], sites[1::2, 0::2], sites[1::2, 1::2]
    assert image.rgb.shape == red.shape + (3,)
    np.testing.assert_allclose(image.rgb[..., 0], red, atol=DECODE_TOLERANCE)
    np.testing.assert_allclose(image.rgb[..., 1], (green1 + green2) / 2, atol=2 * DECODE_TOLERANCE)
    np.testing.assert_allclose(image.rgb[..., 2], blue, atol=DECODE_TOLERANCE)


@pytest.mark.parametrize("cfa", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_every_bayer_layout_decodes_to_its_colours(tmp_path, cfa):
    colour = np.array([0.6, 0.3, 0.1])
    layout = {"RGGB": [[0, 1], [1, 2]], "BGGR": [[2, 1], [1, 0]], "GRBG": [[1, 0], [2, 1]], "GBRG": [[1, 2], [0, 1]]}
    channel = np.tile(np.array(layout[cfa]), (16, 16))
    mosaic = np.rint(BLACK + colour[channel] * (WHITE - BLACK))
    image = decode_linear(_dng(tmp_path, "a.dng", mosaic, cfa=cfa))
    np.testing.assert_allclose(image.rgb[4:-4, 4:-4], np.broadcast_to(colour, (24, 24, 3)), atol=1e-4)


def test_exposure_time_camera_and_levels_come_from_the_dng(tmp_path):
    mosaic = np.full((24, 32), 3000)
    image = decode_linear(
        _dng(tmp_path, "a.dng", mosaic, exposure_s=1 / 250, camera="rig cam007", black_level=100, white_level=4095)
    )
    assert image.exposure_s == pytest.approx(1 / 250, rel=1e-12)
    assert image.camera == "btfdome rig cam007"
    assert (image.black_level, image.white_level) == (100, 4095)
    np.testing.assert_allclose(image.rgb, (3000 - 100) / (4095 - 100), atol=DECODE_TOLERANCE)


def test_saturated_sites_are_masked_with_the_demosaic_reach(tmp_path):
    mosaic = np.full((40, 40), BLACK + 0.5 * (WHITE - BLACK))
    mosaic[20, 20] = WHITE
    just_below = BLACK + (SATURATION_FRACTION - 0.01) * (WHITE - BLACK)
    mosaic[5, 5] = just_below
    path = _dng(tmp_path, "a.dng", mosaic)
    full = decode_linear(path)
    expected = np.zeros((40, 40), bool)
    expected[18:23, 18:23] = True
    np.testing.assert_array_equal(full.saturated, expected)
    half = decode_linear(path, half_size=True)
    assert half.saturated.shape == (20, 20) and np.flatnonzero(half.saturated).tolist() == [10 * 20 + 10]
    assert full.rgb.max() <= 1.0


def test_white_balance_scales_channels_and_marks_what_it_clips(tmp_path):
    colour = np.array([0.3, 0.4, 0.6])
    channel = np.tile(np.array([[0, 1], [1, 2]]), (12, 12))
    path = _dng(tmp_path, "a.dng", np.rint(BLACK + colour[channel] * (WHITE - BLACK)))
    image = decode_linear(path, white_balance=(2.0, 1.0, 2.0), half_size=True)
    np.testing.assert_allclose(image.rgb[..., 0], 0.6, atol=1e-4)
    np.testing.assert_allclose(image.rgb[..., 1], 0.4, atol=1e-4)
    np.testing.assert_allclose(image.rgb[..., 2], 1.0)  # 1.2 clipped
    assert image.saturated.all()
    with pytest.raises(InputError, match="white balance"):
        decode_linear(path, white_balance=(1.0, -1.0, 1.0))


def test_truncated_and_foreign_files_are_format_errors(tmp_path):
    rng = np.random.default_rng(5)
    good = _dng(tmp_path, "good.dng", rng.integers(BLACK, WHITE, (64, 96)))
    check_raw(good)
    data = good.read_bytes()
    for n in (len(data) // 2, len(data) - 1, 300):
        cut = tmp_path / f"cut{n}.dng"
        cut.write_bytes(data[:n])
        with pytest.raises(FormatError, match=f"cut{n}.dng"):
            check_raw(cut)
        with pytest.raises(FormatError, match=f"cut{n}.dng"):
            decode_linear(cut)
    png = tmp_path / "picture.png"
    write_png(png, np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(FormatError, match="picture.png"):
        check_raw(png)
    with pytest.raises(InputError, match="no such file") as missing:
        check_raw(tmp_path / "absent.dng")
    assert not isinstance(missing.value, FormatError)


def test_truncated_real_dng_is_a_format_error(tmp_path):
    _needs_realdata()
    cut = tmp_path / "colorchart_cut.dng"
    cut.write_bytes(COLORCHART.read_bytes()[:-1000])
    with pytest.raises(FormatError, match="truncated"):
        check_raw(cut)


def _log_ramp_scene(height, width, stops, top):
    """Radiance (H, W, 3): `stops` stops along the columns down from `top`, a fixed colour."""
    ramp = top * 2.0 ** (-stops * np.arange(width) / (width - 1))
    colour = np.array([1.0, 0.8, 0.6])
    return np.broadcast_to(ramp[None, :, None] * colour, (height, width, 3)).astype(np.float32)


def test_three_exposures_of_fourteen_stops_merge_within_one_percent(tmp_path, rng):
    # A sensor with a huge well and no read noise: the brackets differ from the truth only by clipping
    # and 14-bit quantization, so the merge itself is what is measured.
    sensor = SensorModel(full_well_e=1e9, read_noise_e=0.0, vignetting=0.0, sensitivity=1e9)
    times = [1 / 1000, 16 / 1000, 256 / 1000]
    scene = _log_ramp_scene(32, 240, 14, 0.9 / times[0])
    scene[:, :8] *= 4.0  # brighter than even the shortest exposure can hold
    paths = []
    for i, t in enumerate(times):
        mosaic = expose(scene, t, sensor, rng)
        paths.append(tmp_path / f"b{i}.dng")
        write_dng(paths[i], mosaic, black_level=sensor.black_level, white_level=sensor.white_level, exposure_s=t)
    out = tmp_path / "merged.exr"
    result = merge_to_exr(reversed(paths), out)
    assert result["inputs"] == 3 and sorted(result["exposures_s"]) == pytest.approx(times)
    merged = read_exr(out)
    truth = scene * (sensor.sensitivity / sensor.full_well_e)
    unsaturated_somewhere = truth[..., 0] * times[0] < SATURATION_FRACTION - 0.02
    core = (slice(4, -4), slice(12, -4))  # away from the demosaic's image border
    relative = np.abs(merged / truth - 1.0)[core][unsaturated_somewhere[core]]
    assert relative.size > 0.9 * unsaturated_somewhere[core].size
    assert relative.max() < HDR_RELATIVE_TOLERANCE
    images = [decode_linear(p) for p in paths]
    radiance, valid = merge_brackets(images)
    assert not valid[:, :6].any() and valid[:, 12:].all()
    assert result["valid_fraction"] == pytest.approx(valid.mean())
    # Where every exposure clipped, the shortest one gives a lower bound.
    assert np.all(radiance[:, :6] <= truth[:, :6]) and np.allclose(radiance[4:-4, 2:6], 1 / times[0], rtol=1e-3)


def test_noise_weighting_is_the_maximum_likelihood_estimate_for_shot_noise(rng):
    shape = (6, 7, 3)
    times = [0.01, 0.04, 0.16]
    brackets = []
    for t in times:
        v = rng.uniform(0.0, 1.0, shape).astype(np.float32)
        brackets.append((v, t, v.max(axis=2) > 0.9))
    radiance, valid = merge_brackets(brackets, read_noise_e=0.0)
    ok = np.stack([~s for _, _, s in brackets])[..., None]
    vs = np.stack([v for v, _, _ in brackets])
    ts = np.array(times)[:, None, None, None]
    expected = np.sum(ok * vs, axis=0) / np.sum(ok * ts, axis=0)
    np.testing.assert_allclose(radiance[valid], expected[valid], rtol=1e-5)
    hat, _ = merge_brackets(brackets, weighting="hat")
    w = ok * ts * np.maximum(np.minimum(vs, 1 - vs), 1e-4)
    np.testing.assert_allclose(hat[valid], (np.sum(w * vs / ts, axis=0) / np.sum(w, axis=0))[valid], rtol=1e-5)


@pytest.mark.parametrize("weighting", ["noise", "hat"])
def test_noisy_brackets_merge_without_bias_and_beat_the_best_single_exposure(rng, weighting):
    sensor = SensorModel(vignetting=0.0)
    levels = np.array([0.02, 0.2, 2.0, 20.0])
    scene = np.repeat(levels, 50)[None, :, None] * np.ones((50, 1, 3), np.float32)
    times = [1 / 1000, 1 / 125, 1 / 15]
    brackets = []
    for t in times:
        mosaic = expose(scene, t, sensor, rng)
        v = (mosaic.astype(np.float32) - sensor.black_level) / (sensor.white_level - sensor.black_level)
        sat = mosaic >= sensor.black_level + SATURATION_FRACTION * (sensor.white_level - sensor.black_level)
        brackets.append((np.repeat(v[..., None], 3, axis=2), t, sat))
    radiance, valid = merge_brackets(brackets, weighting=weighting)
    assert valid.all()
    truth = levels * sensor.sensitivity / sensor.full_well_e
    for i, x in enumerate(truth):
        patch = radiance[:, 50 * i : 50 * (i + 1), 0]
        assert patch.mean() == pytest.approx(x, rel=PATCH_MEAN_TOLERANCE)
        singles = [np.std(v[:, 50 * i : 50 * (i + 1), 0] / t) for v, t, s in brackets if not s[:, 50 * i].any()]
        assert patch.std() <= 1.05 * min(singles)


def test_merge_rejects_bad_brackets(tmp_path):
    v = np.zeros((4, 4, 3), np.float32)
    sat = np.zeros((4, 4), bool)
    with pytest.raises(InputError, match="choose one of noise, hat"):
        merge_brackets([(v, 0.1, sat)], weighting="debevec")
    with pytest.raises(InputError, match="size"):
        merge_brackets([(v, 0.1, sat), (np.zeros((4, 5, 3), np.float32), 0.2, np.zeros((4, 5), bool))])
    with pytest.raises(InputError, match="exposure time unknown"):
        merge_brackets([(v, None, sat)])
    with pytest.raises(DataError, match="NaN"):
        merge_brackets([(v + np.nan, 0.1, sat)])
    with pytest.raises(DataError, match="positive"):
        merge_brackets([(v, -1.0, sat)])
    out = tmp_path / "x.exr"
    out.write_bytes(b"keep me")
    with pytest.raises(InputError, match="already exists"):
        merge_to_exr([tmp_path / "absent.dng"], out)
    assert out.read_bytes() == b"keep me"
    with pytest.raises(InputError, match="one per file"):
        merge_to_exr([tmp_path / "a.dng"], tmp_path / "y.exr", exposures_s=[0.1, 0.2])
