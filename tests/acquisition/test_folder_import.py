import json

import numpy as np
import pytest

from acquisition.folder_import import import_image_folder
from acquisition.measurement import Measurement
from btfcore.directions import sampling
from btfcore.errors import DataError, FormatError, InputError
from btfcore.images import write_exr, write_png

PNG16_TOLERANCE = 1.0 / 65535


def _folder(tmp_path, rng, kind="exr", n=3, size=(10, 12)):
    folder = tmp_path / "scan"
    folder.mkdir()
    dirs = sampling("dome1-13").directions[:n]
    (folder / "directions.json").write_text(json.dumps({"views": dirs.tolist(), "lights": dirs.tolist()}))
    data = rng.random((n, n) + size + (3,), dtype=np.float32)
    for v in range(n):
        for l in range(n):
            if kind == "exr":
                write_exr(folder / f"v{v:03d}_l{l:03d}.exr", data[v, l])
            else:
                write_png(folder / f"v{v:03d}_l{l:03d}.png", np.round(data[v, l] * 65535).astype(np.uint16))
    return folder, data


@pytest.mark.parametrize("kind, tolerance", [("exr", 0.0), ("png", PNG16_TOLERANCE)])
def test_import_reads_every_image_linearly(tmp_path, rng, kind, tolerance):
    folder, data = _folder(tmp_path, rng, kind)
    assert import_image_folder(folder, tmp_path / "m.zarr", progress=False) == (3, 3, 10, 12)
    m = Measurement(tmp_path / "m.zarr")
    np.testing.assert_allclose(m.read_region(m.tiles()[0]), data, atol=tolerance)


def test_missing_image_is_named(tmp_path, rng):
    folder, _ = _folder(tmp_path, rng)
    (folder / "v001_l002.exr").unlink()
    with pytest.raises(DataError, match="1 of 9 images are missing .first: v001_l002"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)
    assert not (tmp_path / "m.zarr").exists()


def test_more_images_than_directions_is_a_count_mismatch(tmp_path, rng):
    folder, data = _folder(tmp_path, rng)
    write_exr(folder / "v003_l000.exr", data[0, 0])
    with pytest.raises(DataError, match="counts do not match"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)


def test_nan_in_an_image_is_named(tmp_path, rng):
    folder, data = _folder(tmp_path, rng)
    bad = data[2, 1].copy()
    bad[0, 0, 1] = np.nan
    write_exr(folder / "v002_l001.exr", bad, overwrite=True)
    with pytest.raises(DataError, match="v002_l001.exr.*NaN"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["scan"]


def test_images_of_different_sizes(tmp_path, rng):
    folder, data = _folder(tmp_path, rng)
    write_exr(folder / "v002_l002.exr", data[0, 0, :5], overwrite=True)
    with pytest.raises(DataError, match="one size"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)


def test_eight_bit_png_is_refused(tmp_path, rng):
    folder, data = _folder(tmp_path, rng, "png")
    write_png(folder / "v000_l001.png", (data[0, 1] * 255).astype(np.uint8), overwrite=True)
    with pytest.raises(FormatError, match="8-bit"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)


def test_directions_file_problems(tmp_path, rng):
    folder, _ = _folder(tmp_path, rng)
    (folder / "directions.json").write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)
    for text in ('{"views": []}', '{"views": "abc", "lights": [[0, 0, 1]]}', "[1, 2]"):
        (folder / "directions.json").write_text(text)
        with pytest.raises(FormatError, match='"views" and "lights"'):
            import_image_folder(folder, tmp_path / "m.zarr", progress=False)
    (folder / "directions.json").unlink()
    with pytest.raises(InputError, match="no directions.json"):
        import_image_folder(folder, tmp_path / "m.zarr", progress=False)
    with pytest.raises(InputError, match="no such folder"):
        import_image_folder(tmp_path / "absent", tmp_path / "m.zarr", progress=False)
