"""The compiled kernels against their numpy references, on seeded random inputs."""

import numpy as np
import pytest

from synthesis.kernels import vote
from synthesis.texture_optimization import grid_positions, vote_reference

#: Compiled and numpy voting sum the same float32 terms in another order.
VOTE_RTOL, VOTE_ATOL = 1e-5, 1e-5


@pytest.mark.parametrize(("shape", "patch", "stride"), [((40, 52), 8, 2), ((33, 30), 4, 2), ((25, 27), 2, 1)])
def test_compiled_voting_matches_the_numpy_reference(rng, shape, patch, stride):
    sample = rng.normal(size=(19, 23, 11)).astype(np.float32)
    gy, gx = np.meshgrid(
        grid_positions(shape[0], patch, stride), grid_positions(shape[1], patch, stride), indexing="ij"
    )
    gy, gx = gy.ravel(), gx.ravel()
    cy = rng.integers(0, sample.shape[0] - patch + 1, len(gy))
    cx = rng.integers(0, sample.shape[1] - patch + 1, len(gy))
    weights = rng.uniform(0.1, 3.0, len(gy))
    acc, wsum = vote(sample, cy, cx, gy, gx, weights, shape, patch)
    ref_acc, ref_wsum = vote_reference(sample, cy, cx, gy, gx, weights, shape, patch)
    assert acc.shape == ref_acc.shape == shape + (11,) and acc.dtype == np.float32
    np.testing.assert_allclose(wsum, ref_wsum, rtol=VOTE_RTOL, atol=VOTE_ATOL)
    np.testing.assert_allclose(acc, ref_acc, rtol=VOTE_RTOL, atol=VOTE_ATOL)
