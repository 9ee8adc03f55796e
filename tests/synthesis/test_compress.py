import numpy as np
import pytest
import zarr

from acquisition.measurement import Measurement, MeasurementWriter, Region
from btfcore.errors import DataError, FormatError, InputError
from synthesis.btf import CompressedBTF, from_log
from synthesis.compress import compress, exact_svd, factorize_channels, log_matrix
from synthesis.evaluate import abrdf_rmse

#: Relative agreement of streamed and exact singular values on a small case.
SINGULAR_VALUE_RTOL = 1e-4
#: The randomized SVD's truncation error above the optimal (Eckart-Young) one, relative.
RANDOMIZED_EXCESS = 0.05
#: Largest relative ABRDF error of a simulated material at k = 64 (its noise alone is 1%).
K64_MAX_RELATIVE_ERROR = 0.03
#: Relative agreement of the stored per-texel compression error with the float64 reference (float32 decode).
TEXEL_ERROR_RTOL = 1e-3


def _low_rank_measurement(path, rng, dirs, size=(30, 40), rank=6):
    """exp(low-rank) - eps radiance: its log matrix has exactly `rank` components."""
    nv = len(dirs)
    u = rng.uniform(0.0, 0.3, size=(nv * nv * 3, rank))
    z = rng.uniform(0.0, 1.0, size=(rank, size[0] * size[1]))
    values = (np.exp(u @ z) - 0.01).astype(np.float32)  # u, z >= 0: exp(u z) >= 1 > eps
    data = values.reshape(nv, nv, 3, *size).transpose(0, 1, 3, 4, 2)
    with MeasurementWriter(path, dirs, dirs, size, tile=16) as w:
        for v in range(nv):
            w.write_view(v, data[v])
    return Measurement(path), data


#: exact_svd (Gram matrix, leading eigenvectors) against numpy's full SVD, float64.
GRAM_RTOL = 1e-9


@pytest.mark.parametrize("shape", [(60, 200), (200, 60)])
def test_exact_svd_is_numpys_full_svd_truncated(rng, shape):
    L = rng.normal(size=(shape[0], 12)) @ rng.normal(size=(12, shape[1])) + 0.01 * rng.normal(size=shape)
    U, S, SV = exact_svd(L.astype(np.float32), 8)
    u, s, vt = np.linalg.svd(L.astype(np.float32).astype(np.float64), full_matrices=False)
    np.testing.assert_allclose(S, s[:8], rtol=GRAM_RTOL)
    np.testing.assert_allclose(U @ SV, (u[:, :8] * s[:8]) @ vt[:8], atol=GRAM_RTOL * s[0])
    np.testing.assert_allclose(U.T @ U, np.eye(8), atol=GRAM_RTOL)
    assert U.shape == (shape[0], 8) and SV.shape == (8, shape[1])


def test_streaming_randomized_svd_matches_numpy_exact_svd(tmp_path, rng, dome13):
    m, data = _low_rank_measurement(tmp_path / "m.zarr", rng, dome13[:5])
    eps = 0.01
    L = log_matrix(data, eps)
    _, s_exact, _ = exact_svd(L, 8)
    streamed = compress(
        m, tmp_path / "r.btf", components=8, method="randomized", eps=eps, block_bytes=20 * 1024, progress=False
    )
    exact = compress(m, tmp_path / "e.btf", components=8, method="exact", eps=eps, progress=False)
    assert streamed["passes"] == 5 and exact["passes"] == 1
    np.testing.assert_allclose(streamed["singular_values"][:6], s_exact[:6], rtol=SINGULAR_VALUE_RTOL)
    np.testing.assert_allclose(exact["singular_values"], s_exact, rtol=1e-6)
    # Both reconstruct the log matrix the same way (up to float32 round-off).
    for name in ("r.btf", "e.btf"):
        b = CompressedBTF(tmp_path / name)
        rec = b.U.reshape(-1, 8) @ np.asarray(b.SV[:]).reshape(8, -1)
        assert np.abs(rec - L).max() < 1e-3 * np.abs(L).max()


def test_the_exact_svd_shows_its_steps_on_the_progress_bar(tmp_path, rng, dome13, monkeypatch, capsys):
    m, _ = _low_rank_measurement(tmp_path / "m.zarr", rng, dome13[:3])
    monkeypatch.setenv("BTFDOME_PROGRESS", "1")
    compress(m, tmp_path / "e.btf", components=4, method="exact", eps=0.01)
    err = capsys.readouterr().err
    assert "compress: exact SVD" in err and "3/3" in err, err
    for step in ("Gram matrix done", "eigenvectors done", "texel errors done"):
        assert step in err, err


def test_error_decreases_as_k_grows_and_k64_is_well_below_the_signal(tmp_path, wood_measurement):
    errors = []
    for k in (1, 4, 16, 64):
        compress(wood_measurement, tmp_path / f"k{k}.btf", components=k, progress=False)
        errors.append(abrdf_rmse(CompressedBTF(tmp_path / f"k{k}.btf"), wood_measurement, progress=False))
    rmse = [e["abrdf_rmse"] for e in errors]
    assert all(a > b for a, b in zip(rmse, rmse[1:])), rmse
    print(f"wood 64x48 dome1-13: ABRDF RMSE by k 1/4/16/64 = {rmse}, relative at k=64 {errors[-1]['relative']:.4f}")
    assert errors[-1]["relative"] < K64_MAX_RELATIVE_ERROR


def test_reconstruction_of_images_and_abrdfs_follows_the_format(tmp_path, wood_measurement):
    compress(wood_measurement, tmp_path / "w.btf", components=12, progress=False)
    b = CompressedBTF(tmp_path / "w.btf")
    sv = np.asarray(b.SV[:])
    expected = np.exp(np.einsum("ck,khw->hwc", b.U[3, 5], sv)) - b.eps
    np.testing.assert_allclose(b.image(3, 5), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b.abrdf(7, 9), np.exp(b.U @ sv[:, 7, 9]) - b.eps, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b.read_region(Region(9, 7, 1, 1))[:, :, 0, 0], b.abrdf(7, 9), rtol=1e-6)
    assert from_log(np.zeros(2, np.float32), b.eps).dtype == np.float32


def test_region_compression_records_where_it_came_from(tmp_path, wood_measurement):
    stats = compress(wood_measurement, tmp_path / "r.btf", components=8, region=Region(10, 4, 30, 20), progress=False)
    b = CompressedBTF(tmp_path / "r.btf")
    assert (b.height, b.width) == (20, 30) and b.attrs["source_region"] == [10, 4, 30, 20]
    r = abrdf_rmse(b, wood_measurement, progress=False)
    assert r["texels"] == 600 and r["relative"] < 0.1
    assert stats["components"] == 8


def test_impossible_components_and_methods(tmp_path, wood_measurement):
    with pytest.raises(InputError, match="use 1 to 36"):
        compress(wood_measurement, tmp_path / "x.btf", components=64, region=Region(0, 0, 6, 6), progress=False)
    with pytest.raises(InputError, match="exact, randomized"):
        compress(wood_measurement, tmp_path / "x.btf", method="magic", progress=False)
    assert not (tmp_path / "x.btf").exists()


@pytest.mark.parametrize("method", ["exact", "randomized"])
def test_nan_found_while_streaming_is_refused_and_nothing_written(tmp_path, rng, dome13, method):
    m, _ = _low_rank_measurement(tmp_path / "m.zarr", rng, dome13[:3])
    arr = zarr.open_group(str(m.path), mode="r+")["radiance"]
    arr[1, 2, 20, 30, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        compress(Measurement(m.path), tmp_path / "x.btf", components=4, method=method, eps=0.01, progress=False)
    assert not (tmp_path / "x.btf").exists()


def test_factorize_channels_matches_numpy_svd_per_channel(tmp_path, rng, dome13):
    """The per-channel streaming SVD (the UBO2014 re-fit) against LAPACK on each channel's own matrix."""
    m, data = _low_rank_measurement(tmp_path / "m.zarr", rng, dome13[:5])
    nv, nl, h, w, _ = data.shape
    transform = lambda block: np.sqrt(np.moveaxis(block, -1, 0).reshape(3, nv * nl, -1))  # any nonlinear map
    U, S, tiles, projections = factorize_channels(m, transform, 6, block_bytes=20 * 1024, progress=False)
    assert U.shape == (3, nv * nl, 6) and S.shape == (3, 6) and len(tiles) > 1
    sv = np.zeros((3, 6, h, w), np.float32)
    for t, values in projections:
        sv[:, :, t.y : t.y + t.h, t.x : t.x + t.w] = values.reshape(3, 6, t.h, t.w)
    full = transform(data.reshape(nv, nl, h * w, 1, 3)).astype(np.float64)  # (3, rows, texels)
    for c in range(3):
        s_exact = np.linalg.svd(full[c], compute_uv=False)
        np.testing.assert_allclose(S[c][:4], s_exact[:4], rtol=SINGULAR_VALUE_RTOL)
        # U^T of the data, expanded again, is the best rank-6 approximation (up to the randomized method's error).
        rec = U[c].astype(np.float64) @ sv[c].reshape(6, -1)
        best = np.sqrt((s_exact[6:] ** 2).sum())
        assert np.linalg.norm(rec - full[c]) <= best * (1 + RANDOMIZED_EXCESS) + 1e-4 * np.linalg.norm(full[c])


@pytest.mark.parametrize("method", ["exact", "randomized"])
def test_every_texel_s_compression_error_is_stored_and_is_the_evaluation_s(tmp_path, wood_measurement, method):
    region = Region(6, 4, 40, 28)
    stats = compress(
        wood_measurement,
        tmp_path / "c.btf",
        components=6,
        region=region,
        method=method,
        block_bytes=2**20,
        progress=False,
    )
    b = CompressedBTF(tmp_path / "c.btf")
    stored = np.asarray(b.compression_error[:], np.float64)
    # the float64 reference: decode every direction, per-texel RMS over views, lights and channels
    got = b.read_region(Region.full(b.height, b.width)).astype(np.float64)
    truth = wood_measurement.read_region(region).astype(np.float64)
    reference = np.sqrt(((got - truth) ** 2).mean(axis=(0, 1, 4)))
    np.testing.assert_allclose(stored, reference, rtol=TEXEL_ERROR_RTOL, atol=1e-7)
    mean = abrdf_rmse(b, wood_measurement, progress=False)["abrdf_rmse"]
    assert stats["abrdf_rmse"] == pytest.approx(mean, rel=TEXEL_ERROR_RTOL)
    assert b.provenance["abrdf_rmse"] == stats["abrdf_rmse"]
    assert stored.std() > 0.1 * stored.mean()  # it varies from texel to texel: a map, not one number


def test_a_btf_with_a_compression_error_of_the_wrong_shape_is_refused(tmp_path, wood_measurement):
    compress(wood_measurement, tmp_path / "c.btf", components=4, region=Region(0, 0, 16, 12), progress=False)
    group = zarr.open_group(str(tmp_path / "c.btf"), mode="a")
    del group["compression_error"]
    group.create_array("compression_error", data=np.zeros((3, 3), np.float32))
    with pytest.raises(FormatError, match="compression_error"):
        CompressedBTF(tmp_path / "c.btf", check_chunks=False)
