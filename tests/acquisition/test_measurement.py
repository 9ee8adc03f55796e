import numpy as np
import pytest
import zarr

from acquisition.measurement import Measurement, MeasurementWriter, Region, tiles
from btfcore.directions import sampling
from btfcore.errors import DataError, FormatError, InputError


def _write(path, data, dirs, tile=16, **kw):
    with MeasurementWriter(path, dirs, dirs, data.shape[2:4], tile=tile, **kw) as w:
        for v in range(len(dirs)):
            w.write_view(v, data[v])
    return Measurement(path)


@pytest.fixture
def dirs():
    return sampling("dome1-13").directions[:4]


@pytest.fixture
def data(rng):
    return rng.random((4, 4, 20, 37, 3), dtype=np.float32)


def test_round_trip_by_image_texel_region_and_dask(tmp_path, dirs, data):
    m = _write(tmp_path / "m.zarr", data, dirs)
    assert (m.n_views, m.n_lights, m.height, m.width) == (4, 4, 20, 37)
    assert m.radiance.chunks == (1, 1, 16, 16, 3)
    np.testing.assert_array_equal(m.image(2, 3), data[2, 3])
    np.testing.assert_array_equal(m.abrdf(5, 30), data[:, :, 5, 30])
    np.testing.assert_array_equal(m.read_region(Region(3, 4, 20, 10)), data[:, :, 4:14, 3:23])
    np.testing.assert_array_equal(m.to_dask()[1, 2].compute(), data[1, 2])
    np.testing.assert_allclose(m.view_dirs, dirs)
    assert m.attrs["format"] == "btfdome.measurement" and m.attrs["size"] == [20, 37]


def test_tiles_cover_a_region_exactly_once():
    r = Region(5, 3, 40, 29)
    cover = np.zeros((40, 50), int)
    for t in tiles(r, 16):
        cover[t.slices] += 1
        assert t.w <= 16 and t.h <= 16
    assert cover[r.slices].min() == 1 and cover.sum() == r.w * r.h


@pytest.mark.parametrize("bad, message", [(np.nan, "NaN"), (-0.5, "negative")])
def test_nan_or_negative_radiance_is_refused_and_nothing_is_written(tmp_path, dirs, data, bad, message):
    data[1, 2, 3, 4, 0] = bad
    with pytest.raises(DataError, match=message):
        _write(tmp_path / "m.zarr", data, dirs)
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_write_leaves_nothing(tmp_path, dirs, data):
    with pytest.raises(KeyboardInterrupt):
        with MeasurementWriter(tmp_path / "m.zarr", dirs, dirs, (20, 37)) as w:
            w.write_view(0, data[0])
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_missing_images_are_an_error_not_zeros(tmp_path, dirs, data):
    with pytest.raises(DataError, match="never written"):
        with MeasurementWriter(tmp_path / "m.zarr", dirs, dirs, (20, 37)) as w:
            w.write_view(0, data[0])
    assert list(tmp_path.iterdir()) == []


def test_a_half_written_store_does_not_read_as_a_measurement(tmp_path, dirs, data):
    """What a crash leaves (arrays without the final attributes) is refused."""
    g = zarr.open_group(str(tmp_path / "m.zarr"), mode="w")
    g.create_array("radiance", data=data)
    with pytest.raises(FormatError, match="no 'format' attribute"):
        Measurement(tmp_path / "m.zarr")


def test_existing_output_is_kept_unless_overwrite(tmp_path, dirs, data):
    _write(tmp_path / "m.zarr", data, dirs)
    with pytest.raises(InputError, match="already exists"):
        _write(tmp_path / "m.zarr", data, dirs)
    m = _write(tmp_path / "m.zarr", data * 2, dirs, overwrite=True)
    np.testing.assert_array_equal(m.image(0, 0), 2 * data[0, 0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.zarr"]


def test_unknown_format_version_and_foreign_folders(tmp_path, dirs, data):
    m = _write(tmp_path / "m.zarr", data, dirs)
    zarr.open_group(str(m.path), mode="r+").attrs["format_version"] = 99
    with pytest.raises(FormatError, match="version 99 is newer"):
        Measurement(m.path)
    (tmp_path / "plain").mkdir()
    with pytest.raises(FormatError, match="not a btfdome measurement"):
        Measurement(tmp_path / "plain")
    with pytest.raises(InputError, match="no such file"):
        Measurement(tmp_path / "absent.zarr")


def test_mismatched_or_bad_directions(tmp_path, dirs, data):
    with pytest.raises(DataError, match="unit vectors"):
        MeasurementWriter(tmp_path / "m.zarr", dirs * 2, dirs, (4, 4))
    with pytest.raises(DataError, match="below the surface"):
        MeasurementWriter(tmp_path / "m.zarr", dirs * [1, 1, -1], dirs, (4, 4))
    with pytest.raises(DataError, match="expected"):
        with MeasurementWriter(tmp_path / "m.zarr", dirs, dirs, (20, 37)) as w:
            w.write_view(0, data[0, :3])


def test_regions_are_checked():
    with pytest.raises(InputError, match="outside"):
        Region(30, 0, 10, 10).check_inside(20, 37)
    with pytest.raises(InputError, match="empty"):
        Region(0, 0, 0, 10).check_inside(20, 37)
    with pytest.raises(InputError, match="x,y,w,h"):
        Region.parse("1,2,3")
    assert Region.parse("1,2,3,4") == Region(1, 2, 3, 4)
