"""The BLAS thread count of btfdome processes (`btfcore.blas`)."""

import os
import subprocess
import sys

from threadpoolctl import threadpool_info

from btfcore.blas import USER_VARIABLES, default_blas_threads, limit_blas_threads

_CHILD_COUNT = (
    "import numpy, threadpoolctl; "
    "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'))"
)


def _blas_threads():
    return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_the_count_holds_in_this_process_and_in_the_processes_it_starts(monkeypatch):
    for name in USER_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    try:
        assert limit_blas_threads(2) == 2
        assert _blas_threads() == {2} and os.environ["OPENBLAS_NUM_THREADS"] == "2"
        child = subprocess.run([sys.executable, "-c", _CHILD_COUNT], capture_output=True, text=True, check=True)
        assert child.stdout.strip() == "2"
    finally:
        monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
        limit_blas_threads(1)  # the test session's own count (tests/conftest.py)
    assert _blas_threads() == {1}


def test_a_count_the_user_chose_stands(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert limit_blas_threads() is None
    assert "OPENBLAS_NUM_THREADS" not in os.environ


def test_the_default_leaves_the_pipelines_own_two_workers_their_cores():
    assert default_blas_threads() == max(1, (os.cpu_count() or 1) // 2)
