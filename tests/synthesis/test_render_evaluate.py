import numpy as np
import pytest

from acquisition.measurement import Measurement, MeasurementWriter, Region
from btfcore.directions import from_theta_phi
from btfcore.errors import DataError, InputError
from btfcore.images import read_exr, write_png
from synthesis.btf import CompressedBTF, open_source
from synthesis.compress import compress
from synthesis.evaluate import abrdf_rmse
from synthesis.render import render_flat, save_render, srgb_encode, tonemap

#: Eq. 11 computed here and by a plain reference must agree this closely (relative).
RMSE_RTOL = 1e-9
#: Renders of a measurement and its k = 64 compression differ by at most this relative RMS.
RENDER_MATCH_RELATIVE_RMS = 0.03


def _eq11_reference(a, b):
    """Plain numpy Eq. 11 on (n_views, n_lights, H, W, 3) arrays."""
    diff = (a.astype(np.float64) - b) ** 2
    per_texel = np.sqrt(diff.transpose(2, 3, 0, 1, 4).reshape(a.shape[2] * a.shape[3], -1).mean(axis=1))
    return per_texel.mean()


def _store(path, data, dirs, tile=8, provenance=None):
    """A measurement of `data` (n_views, n_lights, H, W, 3); 8-texel tiles by default, so that small stores have
    several."""
    with MeasurementWriter(path, dirs, dirs, data.shape[2:4], tile=tile, provenance=provenance) as w:
        for v in range(len(dirs)):
            w.write_view(v, data[v])
    return Measurement(path)


def test_abrdf_rmse_matches_a_plain_reference(tmp_path, rng, dome13):
    dirs = dome13[:3]
    a = rng.random((3, 3, 13, 17, 3), dtype=np.float32)
    b = a + rng.normal(scale=0.1, size=a.shape).clip(-0.5, 0.5).astype(np.float32) ** 2
    ma, mb = _store(tmp_path / "a.zarr", a, dirs), _store(tmp_path / "b.zarr", b, dirs)
    r = abrdf_rmse(ma, mb, progress=False)
    assert r["texels"] == 13 * 17
    assert r["abrdf_rmse"] == pytest.approx(_eq11_reference(a, b), rel=RMSE_RTOL)
    sub = abrdf_rmse(ma, mb, Region(2, 3, 9, 5), progress=False)
    assert sub["abrdf_rmse"] == pytest.approx(_eq11_reference(a[:, :, 3:8, 2:11], b[:, :, 3:8, 2:11]), rel=RMSE_RTOL)
    assert abrdf_rmse(ma, ma, progress=False)["abrdf_rmse"] == 0.0


def test_evaluation_refuses_what_cannot_be_compared(tmp_path, rng, dome13):
    a = rng.random((3, 3, 8, 8, 3), dtype=np.float32)
    ma = _store(tmp_path / "a.zarr", a, dome13[:3])
    other = _store(tmp_path / "b.zarr", a[:2, :2], dome13[:2])
    with pytest.raises(DataError, match="3 view directions but b.zarr has 2"):
        abrdf_rmse(ma, other, progress=False)
    rotated = _store(tmp_path / "c.zarr", a, dome13[[0, 2, 1]])
    with pytest.raises(DataError, match="different view directions"):
        abrdf_rmse(ma, rotated, progress=False)
    small = _store(tmp_path / "d.zarr", a[:, :, :4], dome13[:3])
    with pytest.raises(InputError, match="do not cover the same texels"):
        abrdf_rmse(small, ma, progress=False)
    with pytest.raises(InputError, match="outside"):
        abrdf_rmse(ma, ma, Region(4, 4, 8, 8), progress=False)


def test_a_region_btf_is_compared_only_with_the_measurement_it_came_from(tmp_path, rng, dome13):
    """A BTF compressed from a region is compared with that region of its source, or of a BTF compressed
    from the same source; another measurement (other provenance, or another size) is refused, not compared
    with its corner (a newcomer's trial: 32x32 wood against 64x64 leather gave a number, exit 0)."""
    dirs = dome13[:3]
    a = rng.random((3, 3, 16, 16, 3), dtype=np.float32)
    source = _store(tmp_path / "a.zarr", a, dirs, provenance={"family": "a"})
    other = _store(tmp_path / "b.zarr", a[::-1], dirs, provenance={"family": "b"})
    larger = _store(tmp_path / "c.zarr", np.tile(a, (1, 1, 2, 1, 1)), dirs, provenance={"family": "a"})
    compress(source, tmp_path / "r.btf", components=4, region=Region(4, 6, 8, 5), progress=False)
    compress(source, tmp_path / "w.btf", components=4, progress=False)
    part, whole = CompressedBTF(tmp_path / "r.btf"), CompressedBTF(tmp_path / "w.btf")
    assert CompressedBTF(tmp_path / "r.btf").provenance["source_size"] == [16, 16]
    rec = part.read_region(Region(0, 0, 8, 5)).astype(np.float64)
    expected = _eq11_reference(rec, a[:, :, 6:11, 4:12])
    assert abrdf_rmse(part, source, progress=False)["abrdf_rmse"] == pytest.approx(expected, rel=RMSE_RTOL)
    near = _eq11_reference(rec, np.asarray(whole.read_region(Region(4, 6, 8, 5)), np.float64))
    assert abrdf_rmse(part, whole, progress=False)["abrdf_rmse"] == pytest.approx(near, rel=RMSE_RTOL)
    for reference in (other, larger):
        with pytest.raises(InputError, match="come from different measurements; give the measurement r.btf"):
            abrdf_rmse(part, reference, progress=False)


def test_measurement_and_compressed_btf_render_alike(tmp_path, wood_measurement):
    compress(wood_measurement, tmp_path / "w.btf", components=64, progress=False)
    btf = CompressedBTF(tmp_path / "w.btf")
    for view, light in [((0, 0), (0, 0)), ((30, 75), (30, 255)), ((15, 40), (20, 200))]:
        v, l = from_theta_phi(*view), from_theta_phi(*light)
        a, b = render_flat(wood_measurement, v, l), render_flat(btf, v, l)
        rel = np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(a**2))
        assert rel < RENDER_MATCH_RELATIVE_RMS, (view, light, rel)


def test_rendering_at_a_sampled_direction_returns_that_image(wood_measurement):
    d = wood_measurement.view_dirs
    np.testing.assert_array_equal(render_flat(wood_measurement, d[4], d[7]), wood_measurement.image(4, 7))


def test_rendering_between_directions_interpolates(wood_measurement):
    d = wood_measurement.light_dirs
    view = wood_measurement.view_dirs[0]
    mid = (d[1] + d[2]) / np.linalg.norm(d[1] + d[2])
    img = render_flat(wood_measurement, view, mid)
    lo = np.minimum(wood_measurement.image(0, 1), wood_measurement.image(0, 2))
    hi = np.maximum(wood_measurement.image(0, 1), wood_measurement.image(0, 2))
    assert np.all(img >= lo - 1e-6) and np.all(img <= hi + 1e-6)


def test_tonemap_and_outputs(tmp_path, rng):
    np.testing.assert_allclose(srgb_encode(np.array([0.0, 0.0031308, 1.0, 2.0])), [0, 0.04045, 1, 1], atol=1e-5)
    img = rng.random((6, 5, 3), dtype=np.float32)
    assert tonemap(img, 1.0)[0, 0, 0] == int(srgb_encode(img[0, 0, 0]) * 255 + 0.5)
    save_render(tmp_path / "a.exr", img)
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr"), img)
    assert save_render(tmp_path / "a.png", img) > 0
    with pytest.raises(InputError, match="already exists"):
        write_png(tmp_path / "a.png", tonemap(img))
    with pytest.raises(InputError, match="unknown image type"):
        save_render(tmp_path / "a.jpg", img)


def test_open_source_tells_measurements_from_btfs(tmp_path, wood_measurement):
    compress(wood_measurement, tmp_path / "w.btf", components=4, progress=False)
    assert isinstance(open_source(tmp_path / "w.btf"), CompressedBTF)
    assert isinstance(open_source(wood_measurement.path), Measurement)
    (tmp_path / "junk").write_text("x")
    with pytest.raises(InputError, match="neither"):
        open_source(tmp_path / "junk")


def test_blur_measure_is_zero_for_itself_and_grows_with_blur(tmp_path, wood_measurement):
    import cv2

    from synthesis.evaluate import blur_measure, radial_log_spectrum

    assert blur_measure(wood_measurement, wood_measurement) == 0.0
    img = wood_measurement.image(0, 0)
    sharp = radial_log_spectrum(img)
    blurred = radial_log_spectrum(cv2.GaussianBlur(img, (0, 0), 2.0))
    assert blurred[-5:].mean() < sharp[-5:].mean() - 1.0, "blur removes high-frequency power"
    data = np.stack(
        [
            [cv2.GaussianBlur(wood_measurement.image(v, l), (0, 0), 1.5) for l in range(wood_measurement.n_lights)]
            for v in range(wood_measurement.n_views)
        ]
    )
    # one tile an image (the renders read whole images): 8-texel tiles made this test write 8112 chunk files
    blurry = _store(tmp_path / "b.zarr", data, wood_measurement.view_dirs, tile=max(data.shape[2:4]))
    assert blur_measure(blurry, wood_measurement) > 0.3


def test_spectrum_distance_is_the_rms_log_power_difference(rng):
    """Against a plain per-pixel loop over the radii: the RMS over channels and radii of the difference of
    log10 radially averaged power spectra (means removed)."""
    from synthesis.evaluate import spectrum_distance

    def log_power(plane):
        f = np.fft.fftshift(np.fft.fft2(plane - plane.mean()))
        h, w = plane.shape
        n = min(h, w) // 2
        sums, counts = np.zeros(n), np.zeros(n)
        for y in range(h):
            for x in range(w):
                r = int(np.hypot(y - h // 2, x - w // 2))
                if r < n:
                    sums[r] += abs(f[y, x]) ** 2
                    counts[r] += 1
        return np.log10(sums[1:] / counts[1:] + 1e-30)

    images, reference = rng.normal(size=(20, 24, 2)), rng.normal(size=(20, 24, 2))
    want = np.sqrt(np.mean([(log_power(images[..., j]) - log_power(reference[..., j])) ** 2 for j in range(2)]))
    assert spectrum_distance(images, reference) == pytest.approx(want, rel=1e-10)
    assert spectrum_distance(reference, reference) == 0.0
