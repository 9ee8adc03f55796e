"""The compiled exposure's row blocks, each drawn from its own generator on the worker threads
(`simulators.camera._NOISE_STREAMS`); its distribution is tested in `test_fast_noise.py`."""

import numpy as np

import simulators._threads as threads
from simulators.camera import _NOISE_STREAMS, SensorModel, expose_signal

#: |correlation| of two blocks' noise must lie within this many standard errors (1 / sqrt(sites)) of 0.
CORRELATION_Z = 5.0


def test_a_seed_gives_the_same_mosaic_whatever_the_thread_count(rng, monkeypatch):
    signal = rng.uniform(0, 3e5, (6 * _NOISE_STREAMS + 2, 90)).astype(np.float32)
    mosaics = []
    for count in (1, 2, 3, _NOISE_STREAMS + 1):
        monkeypatch.setattr(threads, "worker_count", lambda count=count: count)
        mosaics.append(expose_signal(signal, 0.02, SensorModel(), np.random.default_rng(11)))
    for mosaic in mosaics[1:]:
        np.testing.assert_array_equal(mosaic, mosaics[0])


def test_every_row_block_draws_a_stream_of_its_own(monkeypatch):
    """A flat signal: the blocks' noise is neither repeated nor correlated from one block to the next."""
    monkeypatch.setattr(threads, "worker_count", lambda: 2)
    rows = 40
    signal = np.full((rows * _NOISE_STREAMS, 200), 2e4, np.float32)
    mosaic = expose_signal(signal, 0.05, SensorModel(), np.random.default_rng(4)).astype(np.float64)
    blocks = (mosaic - mosaic.mean()).reshape(_NOISE_STREAMS, -1)
    limit = CORRELATION_Z / np.sqrt(blocks.shape[1])
    for a, b in zip(blocks, blocks[1:]):
        assert not np.array_equal(a, b)
        assert abs(np.corrcoef(a, b)[0, 1]) < limit
    assert not np.array_equal(expose_signal(signal, 0.05, SensorModel(), np.random.default_rng(5)), mosaic)
