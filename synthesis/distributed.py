"""Per-tile work on a dask.distributed cluster: connect to a scheduler, map over tiles in order.

Tasks are module-level functions with small arguments (a source's class and
path, a tile, a few scalars), so a worker needs only access to the same
files, never the data itself. Arrays that every task needs (the current
range basis, say) are broadcast once per pass. Results come back in the
order of the items, with a bounded number of tasks in flight, so the client
holds only a few results at a time and sums them in the same order as the
local thread pool does.
"""

from collections import deque
from concurrent.futures import ThreadPoolExecutor

from btfcore.errors import InputError

__all__ = ["connect", "ordered_map", "ordered_results", "CONNECT_TIMEOUT_S", "TASKS_PER_THREAD", "LOCAL_WORKERS"]

#: Seconds to wait for a scheduler before giving up with a one-line error.
CONNECT_TIMEOUT_S = 10
#: Tasks in flight per worker thread: enough to keep workers busy, few enough to bound memory.
TASKS_PER_THREAD = 2
#: Threads of the local executor when no cluster is given.
LOCAL_WORKERS = 2


def connect(address, timeout=None):
    """A `distributed.Client` for the scheduler at `address` (e.g. tcp://10.0.0.5:8786).

    Raises `InputError` when the scheduler cannot be reached within `timeout`
    seconds (default CONNECT_TIMEOUT_S).
    """
    # Imported here, not at the top: it costs half a second at the start of every command.
    from distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S if timeout is None else timeout)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(
            f"cannot reach the dask scheduler at '{address}' ({reason}); start one with "
            "`dask scheduler` and `dask worker ADDRESS`, or leave out --scheduler"
        ) from None


def ordered_map(client, fn, items, shared=()):
    """Yield fn(*item, *shared) for every item of `items`, in order, computed on the cluster.

    `shared` values are sent to every worker once; at most TASKS_PER_THREAD
    tasks per worker thread are in flight. Errors raised by a task are raised
    here, and the remaining tasks are cancelled.
    """
    scattered = [client.scatter(value, broadcast=True) for value in shared]
    window = max(1, TASKS_PER_THREAD * sum(client.nthreads().values()))
    pending = deque()
    items = iter(items)

    def submit_next():
        for item in items:
            pending.append(client.submit(fn, *item, *scattered, pure=False))
            return

    try:
        for _ in range(window):
            submit_next()
        while pending:
            result = pending.popleft().result()
            submit_next()
            yield result
    finally:
        for future in pending:
            future.cancel()
        for future in scattered:
            future.release()


def ordered_results(fn, items, *, client=None, workers=LOCAL_WORKERS):
    """Yield fn(*item) for every item, in order: on `client` (a cluster) or on `workers` local threads,
    with at most TASKS_PER_THREAD tasks per thread in flight either way (bounded memory)."""
    if client is not None:
        yield from ordered_map(client, fn, items)
        return
    pool = ThreadPoolExecutor(workers)
    pending = deque()
    items = iter(items)
    try:
        for item in items:
            pending.append(pool.submit(fn, *item))
            if len(pending) >= TASKS_PER_THREAD * workers:
                break
        while pending:
            result = pending.popleft().result()
            for item in items:
                pending.append(pool.submit(fn, *item))
                break
            yield result
    finally:
        pool.shutdown(cancel_futures=True)
