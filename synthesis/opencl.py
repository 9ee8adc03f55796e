"""OpenCL backend (pyopencl): the nearest-neighbour search of Texture Optimization as a kernel.

Same contract as `synthesis.nearest.nearest_numpy`: for each query the
index of the candidate with the smallest squared distance and that distance
(the first index on ties). Each work-item handles one query; a work-group
stages tiles of candidates in local memory. Runs on any OpenCL device: a
GPU driver, or PoCL's CPU device (the pocl-binary-distribution wheel).
"""

import warnings

import numpy as np

from btfcore.errors import InputError
from synthesis.nearest import nearest_kdtree, nearest_numpy

__all__ = ["OpenCLNearest", "find_device", "backend_nearest", "BACKENDS"]

BACKENDS = ("auto", "kdtree", "numpy", "opencl")
_GROUP = 64
_TILE = 64

_SOURCE = r"""
__kernel void nearest(__global const float *q, __global const float *c, __global const float *c_norm,
                      const int n_q, const int n_c, const int d,
                      __global int *best_idx, __global float *best_dist, __local float *tile)
{
    const int i = get_global_id(0);
    const int lid = get_local_id(0);
    const int lsize = get_local_size(0);
    float qn = 0.0f;
    if (i < n_q)
        for (int k = 0; k < d; ++k) qn += q[i * d + k] * q[i * d + k];
    float best = INFINITY;
    int bi = 0;
    for (int j0 = 0; j0 < n_c; j0 += TILE) {
        const int count = min(TILE, n_c - j0);
        for (int t = lid; t < count * d; t += lsize) tile[t] = c[j0 * d + t];
        barrier(CLK_LOCAL_MEM_FENCE);
        if (i < n_q) {
            for (int j = 0; j < count; ++j) {
                float dot = 0.0f;
                for (int k = 0; k < d; ++k) dot += q[i * d + k] * tile[j * d + k];
                const float dist = c_norm[j0 + j] - 2.0f * dot;
                if (dist < best) { best = dist; bi = j0 + j; }
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (i < n_q) { best_idx[i] = bi; best_dist[i] = fmax(best + qn, 0.0f); }
}
"""


def find_device(gpu_only=False):
    """The first OpenCL GPU device, else (unless `gpu_only`) the first device of any kind; None if none."""
    try:
        import pyopencl as cl

        devices = [d for p in cl.get_platforms() for d in p.get_devices()]
    except Exception:  # no ICD loader or no platform: there is no OpenCL here
        return None
    gpus = [d for d in devices if d.type & cl.device_type.GPU]
    if gpus:
        return gpus[0]
    return None if gpu_only or not devices else devices[0]


class OpenCLNearest:
    """Exact nearest-neighbour search on one OpenCL device; call like `nearest_numpy`."""

    def __init__(self, device):
        import pyopencl as cl

        self.cl = cl
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", cl.CompilerWarning)
            self.program = cl.Program(self.context, _SOURCE).build(options=[f"-DTILE={_TILE}"])
        self.kernel = cl.Kernel(self.program, "nearest")

    @property
    def name(self):
        return f"opencl:{self.device.name.strip()}"

    def __call__(self, queries, candidates):
        cl = self.cl
        q = np.ascontiguousarray(queries, np.float32)
        c = np.ascontiguousarray(candidates, np.float32)
        n_q, d = q.shape
        mf = cl.mem_flags
        buf = lambda a: cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
        idx = np.empty(n_q, np.int32)
        dist = np.empty(n_q, np.float32)
        idx_buf = cl.Buffer(self.context, mf.WRITE_ONLY, idx.nbytes)
        dist_buf = cl.Buffer(self.context, mf.WRITE_ONLY, dist.nbytes)
        global_size = ((n_q + _GROUP - 1) // _GROUP) * _GROUP
        self.kernel(
            self.queue,
            (global_size,),
            (_GROUP,),
            buf(q),
            buf(c),
            buf(np.einsum("md,md->m", c, c)),
            np.int32(n_q),
            np.int32(len(c)),
            np.int32(d),
            idx_buf,
            dist_buf,
            cl.LocalMemory(4 * _TILE * d),
        )
        cl.enqueue_copy(self.queue, idx, idx_buf)
        cl.enqueue_copy(self.queue, dist, dist_buf)
        return idx.astype(np.int64), dist


def backend_nearest(backend):
    """(search function, backend name) for `auto` (an OpenCL GPU if there is one, else the blocked BLAS
    search), `kdtree`, `numpy` (the blocked BLAS search), `opencl`."""
    if backend not in BACKENDS:
        raise InputError(f"unknown --backend '{backend}'; choose one of {', '.join(BACKENDS)}")
    if backend == "numpy":
        return nearest_numpy, "numpy"
    if backend == "kdtree":
        return nearest_kdtree, "kdtree"
    device = find_device(gpu_only=backend == "auto")
    if device is None:
        if backend == "auto":
            return nearest_numpy, "numpy"
        raise InputError(
            "--backend opencl: no OpenCL device found; install a GPU driver or "
            "pocl-binary-distribution, or use --backend numpy (the CPU search)"
        )
    search = OpenCLNearest(device)
    return search, search.name
