"""Real data for the calibration tests: ../shared/realdata next to the repository."""

from pathlib import Path

import pytest

REALDATA = Path(__file__).parents[2].parent / "shared" / "realdata"


@pytest.fixture(scope="session")
def realdata():
    if not REALDATA.is_dir():
        pytest.skip(f"real data folder {REALDATA} is absent (it holds the calibration photos)")
    return REALDATA
