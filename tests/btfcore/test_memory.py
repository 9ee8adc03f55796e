"""The peak-memory sampler sees the process's own memory and its children's."""

import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from btfcore.memory import PeakMemory, own_peak_rss_mb, psutil_tree_rss_bytes, tree_rss_bytes

#: Bytes a test allocates (and touches), in the process or in a child.
BLOCK = 200 * 2**20
#: Share of such a block the sampled peak must show (the rest: pages the allocator keeps or shares).
SEEN_FRACTION = 0.9
INTERVAL_S = 0.01
#: Two readings of a live process tree, one after the other, differ by what it allocated meanwhile.
READ_TOLERANCE_BYTES = 8 * 2**20

_CHILD = (
    f"import sys, time, numpy as np\nblock = np.ones({BLOCK} // 8)\nprint('ready', flush=True)\nsys.stdin.readline()\n"
)


def test_peak_includes_the_process_own_allocation():
    with PeakMemory(interval_s=INTERVAL_S) as peak:
        before = peak.peak_bytes
        block = np.ones(BLOCK // 8)
        time.sleep(5 * INTERVAL_S)
        del block
    assert peak.samples >= 3
    assert peak.peak_bytes - before >= SEEN_FRACTION * BLOCK


def test_a_child_s_own_peak_is_not_its_parent_s():
    """A child started by a process holding BLOCK reports its own peak, not the parent's (`ru_maxrss`
    carries the parent's across fork and exec on Linux); in-process an allocation shows."""
    block = np.ones(BLOCK // 8)
    assert own_peak_rss_mb() >= psutil.Process().memory_info().rss / 2**20 >= SEEN_FRACTION * BLOCK / 2**20
    code = "from btfcore.memory import own_peak_rss_mb; print(own_peak_rss_mb())"
    child = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert 0 < child < own_peak_rss_mb() - SEEN_FRACTION * BLOCK / 2**20
    del block


def test_peak_includes_children_and_their_sum():
    with PeakMemory(interval_s=INTERVAL_S) as peak:
        # the second through a shell that stays: a grandchild counts as well
        commands = [[sys.executable, "-c", _CHILD], ["sh", "-c", f'"{sys.executable}" -c "$0"; true', _CHILD]]
        children = [
            subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for command in commands
        ]
        try:
            for child in children:
                assert child.stdout.readline().strip() == "ready"
            time.sleep(5 * INTERVAL_S)
            alone = psutil.Process().memory_info().rss
            now = tree_rss_bytes(psutil.Process())
            assert now - alone >= 2 * SEEN_FRACTION * BLOCK
            assert now == pytest.approx(psutil_tree_rss_bytes(psutil.Process()), abs=READ_TOLERANCE_BYTES)
        finally:
            for child in children:
                child.communicate("\n", timeout=30)
    assert peak.peak_bytes - alone >= 2 * SEEN_FRACTION * BLOCK
    assert tree_rss_bytes(psutil.Process()) < peak.peak_bytes


def test_bad_interval_and_double_start_are_refused():
    with pytest.raises(ValueError, match="positive"):
        PeakMemory(interval_s=0)
    peak = PeakMemory(interval_s=INTERVAL_S).start()
    try:
        with pytest.raises(RuntimeError, match="already"):
            peak.start()
    finally:
        peak.stop()
