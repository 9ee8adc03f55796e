"""Shared fixtures: small simulated measurements and samples, made once per test session."""

import os
import shutil
import zlib
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from acquisition.measurement import Measurement
from btfcore.directions import sampling
from simulators.materials import render_measurement
from simulators.outside import leather_scene
from synthesis.compress import compress

#: A small material that still has more texels and rows than k = 64 components.
SMALL_SIZE = (48, 64)
#: The tests' temporary folders go to this RAM file system when it has this much room: their stores are many
#: small files, each fsync'd (`btfcore.storage`): on the disk four test files took 138 s, on /dev/shm 85 s.
RAM_TEMP_ROOT, RAM_TEMP_MIN_FREE = Path("/dev/shm"), 4 * 2**30


def pytest_configure(config):
    """One BLAS thread, and `tmp_path` and `tmp_path_factory` under RAM_TEMP_ROOT (pytest's numbered folders
    there, the last three runs kept); OPENBLAS_NUM_THREADS, --basetemp or PYTEST_DEBUG_TEMPROOT set outside
    are kept.

    On 2 cores OpenBLAS threads beside the code's own (two workers per stage, dask threads) and any other load
    spin: a 507 x 3072 SVD (compressing the 48 x 64 wood) took 7.7 s of CPU instead of 0.35 s on the loaded
    machine. Child processes (the demo, the walkthrough) get the same through the variable.
    """
    if "OPENBLAS_NUM_THREADS" not in os.environ:
        os.environ["OPENBLAS_NUM_THREADS"] = "1"
        threadpool_limits(1, user_api="blas")
    if config.option.basetemp or "PYTEST_DEBUG_TEMPROOT" in os.environ or not RAM_TEMP_ROOT.is_dir():
        return
    if shutil.disk_usage(RAM_TEMP_ROOT).free >= RAM_TEMP_MIN_FREE:
        os.environ["PYTEST_DEBUG_TEMPROOT"] = str(RAM_TEMP_ROOT)


@pytest.fixture(scope="session")
def dome13():
    return sampling("dome1-13").directions


@pytest.fixture(scope="session")
def wood_measurement(tmp_path_factory, dome13):
    path = tmp_path_factory.mktemp("materials") / "wood.zarr"
    render_measurement("wood", SMALL_SIZE, dome13, dome13, path, seed=3, progress=False)
    return Measurement(path)


@pytest.fixture(scope="session")
def leather_scene64(tmp_path_factory):
    """The outside-photo scene (`simulators.outside.leather_scene`, 64 x 64 texels) and its centre region
    compressed at k = 32, made once for the photo tests of reprojection and synthesis. Returns `into(folder)`:
    links `truth.zarr` and `sample.btf` into `folder` (read only) and returns (truth, region, holder)."""
    scene = tmp_path_factory.mktemp("leather-scene")
    truth, region, holder = leather_scene(scene, 64)
    compress(truth, scene / "sample.btf", components=32, region=region, progress=False)

    def into(folder):
        for name in ("truth.zarr", "sample.btf"):
            (folder / name).symlink_to(scene / name, target_is_directory=True)
        return Measurement(folder / "truth.zarr"), region, holder

    return into


@pytest.fixture
def rng(request):
    """A generator seeded from the test's name: fresh per test, repeatable across runs."""
    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))
