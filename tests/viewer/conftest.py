"""Two small compressed BTFs of one simulated wood measurement (48 x 64 texels, dome1-13 views and
lights): k = 16 ("truth") and k = 4 ("result"), so comparisons have a difference to show."""

import pytest

from synthesis.compress import compress
from viewer import prepare


@pytest.fixture(scope="session")
def wood_btf(wood_measurement, tmp_path_factory):
    path = tmp_path_factory.mktemp("viewer") / "wood.btf"
    compress(wood_measurement, path, components=16, progress=False)
    return path


@pytest.fixture(scope="session")
def wood_btf_k4(wood_measurement, tmp_path_factory):
    path = tmp_path_factory.mktemp("viewer") / "wood-k4.btf"
    compress(wood_measurement, path, components=4, progress=False)
    return path


@pytest.fixture(scope="session")
def prepared(wood_btf, wood_btf_k4):
    return [prepare(wood_btf, progress=False), prepare(wood_btf_k4, progress=False)]
