import numpy as np
import pytest

from synthesis.steerable import build, reconstruct

#: Reconstruction of even-sized images is exact up to float64 round-off.
RECONSTRUCTION_ATOL = 1e-10


@pytest.mark.parametrize("shape", [(64, 64), (48, 80)])
def test_pyramid_reconstructs_exactly(rng, shape):
    x = rng.normal(size=shape)
    pyr = build(x, n_scales=3, n_orient=4)
    np.testing.assert_allclose(reconstruct(pyr), x, atol=RECONSTRUCTION_ATOL)
    assert [b[0].shape for b in pyr.bands] == [shape, (shape[0] // 2, shape[1] // 2), (shape[0] // 4, shape[1] // 4)]


def test_oriented_bands_respond_to_their_orientation():
    yy, xx = np.mgrid[0:64, 0:64]
    stripes = np.cos(2 * np.pi * xx / 4.0)  # vertical stripes: frequency along x
    pyr = build(stripes, n_scales=2, n_orient=4)
    energy = [float(np.mean(np.abs(b) ** 2)) for b in pyr.bands[0]]
    assert int(np.argmax(energy)) == 0 and energy[0] > 10 * energy[2]


def test_energy_is_split_not_created(rng):
    x = rng.normal(size=(32, 32))
    x -= x.mean()
    pyr = build(x, n_scales=2, n_orient=4)
    pyr.lowpass[:] = 0
    for scale in pyr.bands:
        for b in scale:
            b[:] = 0
    hp_only = reconstruct(pyr)
    assert np.sum(hp_only**2) < np.sum(x**2)
