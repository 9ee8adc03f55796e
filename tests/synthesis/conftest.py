"""A small large-sample setup for the enlargement tests: 64x64 truth, its 32x32 centre compressed.

k = 32 exceeds the 30 rows of random10, so direction constraints can be met exactly.
"""

import pytest

from acquisition.measurement import Measurement, Region
from simulators.materials import render_measurement
from synthesis.btf import CompressedBTF
from synthesis.compress import compress

#: Output size, sample size and where the sample lies, as in the paper's Fig. 3c scaled down.
LARGE, SMALL, AT = (64, 64), (32, 32), (16, 16)


@pytest.fixture(scope="session")
def large_truth(tmp_path_factory, dome13):
    path = tmp_path_factory.mktemp("large") / "truth.zarr"
    render_measurement("leather", LARGE, dome13, dome13, path, seed=5, progress=False)
    return Measurement(path)


@pytest.fixture(scope="session")
def small_sample(large_truth, tmp_path_factory):
    path = tmp_path_factory.mktemp("sample") / "sample.btf"
    compress(large_truth, path, components=32, region=Region(*AT, *SMALL), progress=False)
    return CompressedBTF(path)
