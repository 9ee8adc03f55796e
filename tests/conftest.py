"""Shared fixtures: small simulated measurements, made once per test session."""

import zlib

import numpy as np
import pytest

from acquisition.measurement import Measurement
from btfcore.directions import sampling
from simulators.materials import render_measurement

#: A small material that still has more texels and rows than k = 64 components.
SMALL_SIZE = (48, 64)


@pytest.fixture(scope="session")
def dome13():
    return sampling("dome1-13").directions


@pytest.fixture(scope="session")
def wood_measurement(tmp_path_factory, dome13):
    path = tmp_path_factory.mktemp("materials") / "wood.zarr"
    render_measurement("wood", SMALL_SIZE, dome13, dome13, path, seed=3, progress=False)
    return Measurement(path)


@pytest.fixture
def rng(request):
    """A generator seeded from the test's name: fresh per test, repeatable across runs."""
    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))
