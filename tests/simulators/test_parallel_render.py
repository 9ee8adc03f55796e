"""The compiled renderer split in row blocks over threads (`simulators._threads`) against one serial pass."""

import threading

import numba
import numpy as np
import pytest

import simulators._threads as threads
from btfcore.directions import dome1_geometry, from_theta_phi
from simulators.camera import SampleHolder, look_at_camera, render_scene

#: Row blocks tried against the single block (one pass over the frame on the calling thread): more blocks
#: than threads, and blocks of unequal sizes.
PARTS = (2, 3, 7)


def _scene(rng, height):
    """A random pose, sample texture and distant and point light of a small camera `height` rows high."""
    theta, phi = rng.uniform(0.0, 70.0), rng.uniform(0.0, 360.0)
    position = dome1_geometry().radius_m * from_theta_phi(theta, phi)
    cam = look_at_camera(position, width=96, height=height, focal_px=rng.uniform(250.0, 450.0))
    texture = rng.uniform(0.0, 1.0, (int(rng.integers(5, 60)), int(rng.integers(5, 60)), 3)).astype(np.float32)
    light_dir = from_theta_phi(rng.uniform(0.0, 80.0), rng.uniform(0.0, 360.0))
    light_pos = np.append(rng.uniform(-0.2, 0.2, 2), rng.uniform(0.1, 0.4))
    return cam, texture, ({"light_dir": light_dir}, {"light_pos_m": light_pos})


@pytest.mark.parametrize("supersample", [1, 2, 3])
def test_row_blocks_render_the_serial_image_bit_for_bit(rng, monkeypatch, supersample):
    holder = SampleHolder(sample_size_mm=(30.0, 40.0), background_albedo=rng.uniform(0.1, 0.5))
    for height in (72, 74):
        cam, texture, lights = _scene(rng, height)
        for light in lights:
            monkeypatch.setattr(threads, "worker_count", lambda: 1)
            serial = render_scene(cam, holder, texture, supersample=supersample, **light)
            assert (serial > 0).mean() > 0.5  # the scene is in the frame
            for parts in PARTS:
                monkeypatch.setattr(threads, "worker_count", lambda parts=parts: parts)
                blocks = render_scene(cam, holder, texture, supersample=supersample, **light)
                np.testing.assert_array_equal(blocks.view(np.uint32), serial.view(np.uint32))


def test_row_blocks_cover_the_rows_in_order_in_near_equal_parts():
    for rows in (0, 1, 5, 1200):
        for parts in (1, 2, 3, 8):
            blocks = threads.row_blocks(rows, parts)
            assert len(blocks) == max(1, min(parts, rows))
            assert blocks[0][0] == 0 and blocks[-1][1] == rows
            assert all(stop == start for (_, stop), (start, _) in zip(blocks, blocks[1:]))
            sizes = [stop - start for start, stop in blocks]
            assert max(sizes) - min(sizes) <= 1


def test_blocks_run_on_the_caller_and_the_worker_threads(monkeypatch):
    monkeypatch.setattr(threads, "worker_count", lambda: 2)
    barrier = threading.Barrier(2, timeout=10.0)

    def job(start, stop):
        barrier.wait()  # both blocks at once, or this times out
        return threading.current_thread().name, start, stop

    (first, *_), (second, *_) = threads.for_row_blocks(job, 10)
    assert first == threading.current_thread().name
    assert second.startswith(threads.THREAD_NAME)


def test_the_thread_count_is_numbas(monkeypatch):
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 3)
    assert threads.worker_count() == 3
