"""Decoding a window of a raw photo: a crop is demosaiced, and its pixels are the whole photo's."""

import io
from pathlib import Path

import numpy as np
import pytest
import rawpy

from acquisition.dng import write_dng
from acquisition.raw import _crop_box, _crop_dng, _postprocess, decode_linear
from btfcore.errors import DataError, InputError

COLORCHART = Path(__file__).parents[2].parent / "shared" / "realdata" / "raw" / "colorchart.dng"
#: Seeded random windows per photo, besides the fixed ones (corners, single pixels, the whole photo).
RANDOM_WINDOWS = 8
#: Without the source's colour tags (a raw that is not a DNG) the crop's camera matrix is rebuilt from LibRaw's
#: float32 one: AHD may then take the other direction at near-ties. Measured 4e-5 of the pixels of a
#: 1600x1200 photo of uniform noise (the worst case for ties); allowed: ten times that.
NEAR_TIE_FRACTION = 4e-4


def _photo(tmp_path, rng, shape=(1100, 1300)):
    """A simulated DNG larger than two of LibRaw's 512-site AHD tiles each way (a crop is demosaiced in other
    tiles than the whole): a smooth scene under strong noise (near-ties of AHD's directions everywhere: with a
    crop margin of 4 sites instead of 16 some windows differ), a saturated patch, four per-site black levels."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    scene = 4000 + 3000 * np.sin(x / 37.0) * np.cos(y / 23.0) + rng.uniform(-3000, 3000, shape)
    scene[500:540, 600:700] = 16383
    path = tmp_path / "photo.dng"
    write_dng(
        path,
        np.clip(scene, 0, 16383).astype(np.uint16),
        cfa="GRBG",
        black_level=[510, 512, 514, 516],
        white_level=16383,
        exposure_s=0.02,
    )
    return path


def _windows(rng, w, h):
    mid = (w // 2 - 10, h // 2 - 20, w // 2 + 10, h // 2 + 30)
    fixed = [(0, 0, w, h), (0, 0, 1, 1), (w - 1, h - 1, w, h), mid, (3, 1, w - 2, 40)]
    x0, y0 = rng.integers(0, w - 1, RANDOM_WINDOWS), rng.integers(0, h - 1, RANDOM_WINDOWS)
    x1, y1 = (x0 + 1 + rng.integers(0, w - x0)), (y0 + 1 + rng.integers(0, h - y0))
    return fixed + [tuple(int(v) for v in box) for box in zip(x0, y0, x1, y1)]


def _assert_windows_equal_the_whole(path, rng):
    for half_size in (False, True):
        whole = decode_linear(path, half_size=half_size)
        h, w = whole.saturated.shape
        for x0, y0, x1, y1 in _windows(rng, w, h):
            part = decode_linear(path, half_size=half_size, window=(x0, y0, x1, y1))
            np.testing.assert_array_equal(part.rgb, whole.rgb[y0:y1, x0:x1], err_msg=f"{(x0, y0, x1, y1)}")
            np.testing.assert_array_equal(part.saturated, whole.saturated[y0:y1, x0:x1])
            assert part.black_level_per_channel == whole.black_level_per_channel
            assert (part.exposure_s, part.camera) == (whole.exposure_s, whole.camera)


def test_a_window_decodes_to_the_whole_photos_pixels_bit_for_bit(tmp_path):
    rng = np.random.default_rng(11)
    path = _photo(tmp_path, rng)
    assert decode_linear(path).saturated[520, 650]
    _assert_windows_equal_the_whole(path, rng)


def test_a_window_of_the_real_canon_dng_is_its_whole_decodings(tmp_path):
    if not COLORCHART.is_file():
        pytest.skip(f"real data not found at {COLORCHART} (the shared realdata folder is absent)")
    _assert_windows_equal_the_whole(COLORCHART, np.random.default_rng(12))


def test_without_the_sources_colour_tags_only_near_ties_differ(tmp_path):
    """A raw that is not a DNG has no colour tags to copy: its crop's matrix comes from LibRaw's."""
    path = tmp_path / "noise.dng"
    mosaic = np.random.default_rng(13).integers(600, 15600, (1200, 1600)).astype(np.uint16)
    write_dng(path, mosaic, black_level=600, white_level=16383, exposure_s=0.02)
    wb = [1.0, 1.0, 1.0, 1.0]
    with rawpy.imread(str(path)) as raw:
        whole = _postprocess(raw, wb, False)
        box = _crop_box(raw.raw_image_visible.shape, (0, 0, 1600, 1200), False)
        with rawpy.imread(io.BytesIO(_crop_dng(raw, box, ()))) as crop:
            part = _postprocess(crop, wb, False)
    differ = np.any(part != whole, axis=2)
    assert differ.mean() <= NEAR_TIE_FRACTION


def test_a_photo_of_another_size_or_a_window_outside_it_is_refused(tmp_path):
    path = _photo(tmp_path, np.random.default_rng(14), shape=(60, 80))
    with pytest.raises(DataError, match="80x60 pixels, but 640x480 expected"):
        decode_linear(path, photo_size=(640, 480), window=(0, 0, 10, 10))
    for window in [(0, 0, 81, 10), (5, 5, 5, 10), (-1, 0, 10, 10)]:
        with pytest.raises(InputError, match="not inside its 80x60 pixels"):
            decode_linear(path, window=window)
    assert decode_linear(path, photo_size=(80, 60), window=(70, 50, 80, 60)).rgb.shape == (10, 10, 3)
