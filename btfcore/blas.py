"""How many threads the linear-algebra library under numpy and scipy (OpenBLAS) may start.

The pipeline runs its own parallel work: two workers a stage, dask threads, Statistical Synthesis's
channels, numba kernels, the simulated dome beside the capture. OpenBLAS's threads on top of those
oversubscribe the cores and spin while they wait. On the 2-core development machine (2026-12-16, loaded,
stage by stage on a finished demo, default threads against one): the compression 11.3-16.4 -> 2.6-3.9 s,
the enlargement 41.4 -> 19.9 s (CPU 28.9 -> 14.4 s), the guided-nn baseline's brute-force search 18.3 ->
13.9 s, the rectification unchanged; a 507 x 3072 SVD in the tests 7.7 -> 0.35 CPU s. So every `btfdome`
process and the processes it starts run BLAS with one thread per core the pipeline's own two workers
leave (`default_blas_threads`: 1 on 2 cores; larger machines were not measured), unless the user chose a
count (`USER_VARIABLES`).
"""

import os

__all__ = ["USER_VARIABLES", "default_blas_threads", "limit_blas_threads"]

#: Set by the user, any of these keeps the BLAS thread count as they chose it.
USER_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: The pipeline's own workers a stage (`synthesis.distributed`, the simulated dome beside the capture).
OWN_WORKERS = 2


def default_blas_threads():
    """BLAS threads for a btfdome process: the cores the pipeline's own workers leave, at least 1."""
    return max(1, (os.cpu_count() or 1) // OWN_WORKERS)


def limit_blas_threads(threads=None):
    """Run BLAS with `threads` (default `default_blas_threads()`) in this process and those it starts, unless
    the user set one of `USER_VARIABLES`. Returns the count set, or None where the user's count stands."""
    if any(name in os.environ for name in USER_VARIABLES):
        return None
    threads = default_blas_threads() if threads is None else int(threads)
    os.environ["OPENBLAS_NUM_THREADS"] = str(threads)  # read by OpenBLAS when a child process loads it
    from threadpoolctl import threadpool_limits  # this process, where numpy is loaded already

    threadpool_limits(threads, user_api="blas")
    return threads
