"""A frame's row blocks on the simulator's worker threads, for compiled kernels that release the GIL.

One small pool for the whole process, of `worker_count()` - 1 threads (the caller works the first block
itself), so the cameras never run more threads than NUMBA_NUM_THREADS however many frames are in flight.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor, wait

import numba

__all__ = ["THREAD_NAME", "for_row_blocks", "row_blocks", "worker_count"]

#: Name prefix of the worker threads (`benchmarks/capture_speed.py` counts their CPU as the simulator's).
THREAD_NAME = "simulated-cameras-worker"

_pool = None
_pool_lock = threading.Lock()


def _forget_pool():
    global _pool
    _pool = None


# a forked child has the pool but not its threads: it starts its own, or its frames would wait forever
os.register_at_fork(after_in_child=_forget_pool)


def worker_count():
    """Threads a frame is split over: NUMBA_NUM_THREADS (numba's default: the cores this process may use)."""
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


def row_blocks(rows, parts):
    """min(parts, rows) (at least 1) contiguous (start, stop) ranges that cover range(rows), in order, whose
    sizes differ by at most one."""
    parts = max(1, min(int(parts), rows))
    edges = [rows * i // parts for i in range(parts + 1)]
    return list(zip(edges[:-1], edges[1:]))


def _executor():
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max(1, worker_count() - 1), thread_name_prefix=THREAD_NAME)
        return _pool


def for_row_blocks(job, rows, parts=None):
    """[job(start, stop) for each of `row_blocks(rows, parts)`] (parts: `worker_count()` unless given), the
    first block on this thread and the others on the worker threads at the same time."""
    blocks = row_blocks(rows, worker_count() if parts is None else parts)
    if len(blocks) == 1:
        return [job(*blocks[0])]
    futures = [_executor().submit(job, *block) for block in blocks[1:]]
    try:
        first = job(*blocks[0])
    finally:
        wait(futures)  # never leave a block writing into a frame the caller has given up
    return [first] + [future.result() for future in futures]
