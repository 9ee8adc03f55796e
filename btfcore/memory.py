"""Peak resident memory of a process and its children, sampled on a thread.

The operating system keeps a process's own peak (`ru_maxrss`), but not the peak of a process tree's sum,
and a stage run in child processes (a dask worker, a child per stage) would escape it. `PeakMemory`
samples the resident set size of the process and all its descendants every `interval_s` seconds and keeps
the largest sum. A peak shorter than the interval between two samples can be missed, so the figure is a
lower bound within about one interval's allocation. On Linux a sample reads the tree's own /proc entries
(`children` of each thread, `statm`): 0.9 ms of CPU on a loaded machine where psutil's
`children(recursive=True)`, which reads every process of the system, took 4.9 ms, a tenth of a core at
20 samples a second.
"""

import os
import resource
import sys
import threading

import psutil

__all__ = ["PeakMemory", "tree_rss_bytes", "psutil_tree_rss_bytes", "own_peak_rss_mb", "DEFAULT_INTERVAL_S"]

#: Seconds between two samples: short against any stage worth measuring, about 2% of a core (0.9 ms a sample).
DEFAULT_INTERVAL_S = 0.05


_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def own_peak_rss_mb():
    """This process's own peak resident memory (MiB) since it started its program.

    Not `ru_maxrss`: Linux carries it across fork and exec, so a child started by a process holding 2 GB
    reports at least 2 GB (measured: 1933 MB from a 2 GB parent against the child's own 11 MB). The high-water
    mark of the process's own address space (/proc/self/status VmHWM) starts afresh at exec. Elsewhere
    `ru_maxrss` (bytes on macOS, KiB on other systems)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


def tree_rss_bytes(process):
    """Resident bytes of a `psutil.Process` and all its descendants now (those that end meanwhile count 0)."""
    if os.path.exists(f"/proc/{process.pid}/task/{process.pid}/children"):
        return _proc_tree_rss_bytes(process.pid)
    return psutil_tree_rss_bytes(process)


def _proc_tree_rss_bytes(pid):
    """`tree_rss_bytes` from /proc: each process's resident pages (statm), its children from its threads'."""
    total, stack = 0, [pid]
    while stack:
        member = stack.pop()
        try:
            with open(f"/proc/{member}/statm") as f:
                total += int(f.read().split()[1]) * _PAGE_BYTES
            for task in os.listdir(f"/proc/{member}/task"):
                with open(f"/proc/{member}/task/{task}/children") as f:
                    stack += [int(child) for child in f.read().split()]
        except (OSError, ValueError, IndexError):
            continue  # it ended meanwhile (its children, if any, went to init: they are no longer ours)
    return total


def psutil_tree_rss_bytes(process):
    """`tree_rss_bytes` by psutil (any system; the reference of the /proc reading)."""
    total = 0
    try:
        members = [process, *process.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    for member in members:
        try:
            total += member.memory_info().rss
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return total


class PeakMemory:
    """Sample the resident memory of process `pid` (default: this one) and its children while in use.

    ``with PeakMemory() as peak: work()`` then ``peak.peak_bytes`` (or ``peak.peak_mb``, MiB) is the
    largest sum seen, ``peak.samples`` the number of samples taken. Also usable with `start` and `stop`.
    """

    def __init__(self, pid=None, interval_s=DEFAULT_INTERVAL_S):
        if not interval_s > 0:
            raise ValueError(f"sampling interval must be positive seconds, got {interval_s}")
        self._process = psutil.Process(pid)
        self.interval_s = float(interval_s)
        self.peak_bytes = 0
        self.samples = 0
        self._stop = threading.Event()
        self._thread = None

    @property
    def peak_mb(self):
        """The peak in MiB."""
        return self.peak_bytes / 2**20

    def sample(self):
        """Take one sample now; returns it (bytes)."""
        now = tree_rss_bytes(self._process)
        self.peak_bytes = max(self.peak_bytes, now)
        self.samples += 1
        return now

    def _run(self):
        while not self._stop.wait(self.interval_s):
            self.sample()

    def start(self):
        if self._thread is not None:
            raise RuntimeError("PeakMemory is already sampling")
        self._stop.clear()
        self.sample()
        self._thread = threading.Thread(target=self._run, name="peak-memory", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop sampling (after one last sample); returns the peak in bytes."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            self.sample()
        return self.peak_bytes

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
