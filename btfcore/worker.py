"""One background thread that works through a queue of jobs in order (capture verification, simulated cameras)."""

import queue
import threading

__all__ = ["JobThread"]


class JobThread:
    """Call `handle(*job)` for every job `put`, in order, on one daemon thread; an exception a job raises
    goes to `on_error(exception)` and the thread carries on with the next job."""

    def __init__(self, name, handle, on_error):
        self._handle, self._on_error = handle, on_error
        self._queue = queue.Queue()
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def put(self, *job):
        self._queue.put(job)

    def join(self):
        """Wait until every job put so far is handled."""
        self._queue.join()

    def close(self, timeout=None):
        """Handle the jobs still queued, then stop the thread."""
        self._queue.put(None)
        self._thread.join(timeout)

    def _work(self):
        while True:
            job = self._queue.get()
            try:
                if job is None:
                    return
                self._handle(*job)
            except BaseException as e:  # reported, never lost with the thread
                self._on_error(e)
            finally:
                self._queue.task_done()
