"""Compression on a dask.distributed LocalCluster gives the local result; errors stay one line."""

import json
import shutil

import numpy as np
import pytest
import zarr
from distributed import Client, LocalCluster

from acquisition.measurement import Measurement, MeasurementWriter
from btfcore.errors import DataError
from pipeline.cli import main
from synthesis import distributed
from synthesis.btf import CompressedBTF
from synthesis.compress import compress

#: Largest difference of U and SV between the cluster and local threads, relative to each array's peak:
#: the same float32 products, possibly blocked differently by BLAS in another process.
CLUSTER_VS_LOCAL_RTOL = 1e-5
#: Reconstruction's einsum over all lights at once against CompressedBTF.image's per-image einsum (float32).
RECONSTRUCT_RTOL = 1e-5
#: Seconds the unreachable-scheduler test waits (the command's default is CONNECT_TIMEOUT_S).
SHORT_CONNECT_TIMEOUT_S = 1


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster):
    with Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def tiled_measurement(tmp_path_factory, dome13):
    """A 48x40 measurement in 16x16 chunks: 9 tiles (some partial), so passes really are split."""
    rng = np.random.default_rng(11)
    path = tmp_path_factory.mktemp("dist") / "m.zarr"
    nv, size = 6, (48, 40)
    u = rng.uniform(0.0, 0.3, (nv * nv * 3, 5))
    z = rng.uniform(0.0, 1.0, (5, size[0] * size[1]))
    values = np.exp(u @ z + rng.normal(0, 0.01, (len(u), z.shape[1]))).astype(np.float32)
    data = values.reshape(nv, nv, 3, *size).transpose(0, 1, 3, 4, 2)
    with MeasurementWriter(path, dome13[:nv], dome13[:nv], size, tile=16) as w:
        for v in range(nv):
            w.write_view(v, data[v])
    return Measurement(path)


def _aligned_max_difference(a, b):
    """Max |a - b| / max |b| after fixing each component's sign on b (an SVD's U and V are signed)."""
    ua, ub = a.U.reshape(-1, a.components), b.U.reshape(-1, b.components)
    signs = np.sign(np.sum(ua * ub, axis=0))
    sva, svb = np.asarray(a.SV[:]), np.asarray(b.SV[:]) * signs[:, None, None]
    du = np.abs(ua - ub * signs).max() / np.abs(ub).max()
    dsv = np.abs(sva - svb).max() / np.abs(svb).max()
    return du, dsv


@pytest.mark.parametrize("method", ["randomized", "exact"])
def test_cluster_compression_matches_local_threads(tiled_measurement, client, tmp_path, method):
    local = compress(tiled_measurement, tmp_path / "local.btf", components=6, method=method, progress=False)
    remote = compress(
        tiled_measurement, tmp_path / "remote.btf", components=6, method=method, client=client, progress=False
    )
    assert remote["executor"].startswith("dask.distributed") and local["executor"].startswith("local threads")
    assert remote["passes"] == local["passes"] == (5 if method == "randomized" else 1)
    np.testing.assert_allclose(remote["singular_values"], local["singular_values"], rtol=CLUSTER_VS_LOCAL_RTOL)
    du, dsv = _aligned_max_difference(CompressedBTF(tmp_path / "remote.btf"), CompressedBTF(tmp_path / "local.btf"))
    assert du <= CLUSTER_VS_LOCAL_RTOL and dsv <= CLUSTER_VS_LOCAL_RTOL, (du, dsv)


def test_a_worker_error_reaches_the_caller_and_leaves_no_output(tiled_measurement, client, tmp_path):
    bad = tmp_path / "bad.zarr"
    shutil.copytree(tiled_measurement.path, bad)
    zarr.open_array(str(bad / "radiance"), mode="r+")[2, 3, 40, 30, 1] = np.nan  # in the last tile row
    with pytest.raises(DataError, match="NaN"):
        compress(
            Measurement(bad),
            tmp_path / "out.btf",
            components=4,
            method="randomized",
            eps=0.01,
            client=client,
            progress=False,
        )
    assert not (tmp_path / "out.btf").exists()


def test_ordered_map_keeps_order_with_few_tasks_in_flight(client):
    items = [(float(i), 3.0) for i in range(23)]
    assert list(distributed.ordered_map(client, pow, items)) == [float(i) ** 3 for i in range(23)]
    shared = np.arange(5.0)
    assert (
        list(distributed.ordered_map(client, np.multiply, [(2.0,), (3.0,)], (shared,)))[1].tolist()
        == (3.0 * shared).tolist()
    )


def test_compress_command_with_scheduler(tiled_measurement, cluster, tmp_path, capsys):
    argv = [
        "compress",
        str(tiled_measurement.path),
        "--components",
        "4",
        "--method",
        "randomized",
        "--scheduler",
        cluster.scheduler_address,
        "--out",
        str(tmp_path / "c.btf"),
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["executor"] == f"dask.distributed ({cluster.scheduler_address})" and out["passes"] == 5
    assert CompressedBTF(tmp_path / "c.btf").components == 4


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "not-an-address"])
def test_an_unreachable_scheduler_exits_2_with_one_line(tiled_measurement, tmp_path, capsys, monkeypatch, address):
    monkeypatch.setattr(distributed, "CONNECT_TIMEOUT_S", SHORT_CONNECT_TIMEOUT_S)
    argv = ["compress", str(tiled_measurement.path), "--scheduler", address, "--out", str(tmp_path / "c.btf")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot reach the dask scheduler" in err and address in err, err
    assert not (tmp_path / "c.btf").exists()


def test_reconstruct_locally_and_on_the_cluster_gives_the_btf_images(tiled_measurement, tmp_path, cluster, capsys):
    """Full-resolution reconstruction, per (view, tile) block, equals CompressedBTF.image (the reference)."""
    compress(tiled_measurement, tmp_path / "r.btf", components=5, progress=False)
    btf = CompressedBTF(tmp_path / "r.btf")
    assert len(btf.tiles()) == 9  # the measurement's 16x16 chunks: blocks really are assembled
    assert main(["reconstruct", str(tmp_path / "r.btf"), "--out", str(tmp_path / "local.zarr")]) == 0
    assert (
        main(
            [
                "reconstruct",
                str(tmp_path / "r.btf"),
                "--scheduler",
                cluster.scheduler_address,
                "--out",
                str(tmp_path / "cluster.zarr"),
            ]
        )
        == 0
    )
    local, remote = Measurement(tmp_path / "local.zarr"), Measurement(tmp_path / "cluster.zarr")
    np.testing.assert_array_equal(np.asarray(local.radiance[:]), np.asarray(remote.radiance[:]))
    for v in range(btf.n_views):
        for li in range(btf.n_lights):
            np.testing.assert_allclose(local.image(v, li), btf.image(v, li), rtol=RECONSTRUCT_RTOL, atol=0)
