"""The paper's BTF enlargement (Algorithm 1), from a compressed sample and a constraint set.

1. Z = S V^T of the sample as a k-channel image; the constraint model gives
   the sample's own log constraint values log C_S(z) (Eq. 2 and Eq. 10).
2. Texture Optimization on I = [Z ; w log C_S] with targets w log C (the
   photographs), lambda pulling the constrained channels to them (Eq. 3).
3. (stages to+ps and full: Statistical Synthesis and the constrained blend,
   alternating until the change is below a tolerance; not yet built.)
4. The constraint channels are dropped; the result is a compressed BTF with
   the sample's U and the synthesized eigen-textures as SV.

w scales the constraint channels so that their total variance over the
sample is CONSTRAINT_EMPHASIS times that of the eigen-textures, so that the
photographs guide the nearest-neighbour search (measured in docs/method.md:
emphasis 16 beats 1 on every constraint kind).
"""

import resource
import time

import numpy as np

from acquisition import __version__
from acquisition.errors import InputError
from synthesis.btf import BTFWriter
from synthesis.constraint_model import ConstraintModel
from synthesis.texture_optimization import TOParams, texture_optimization

__all__ = ["enlarge", "STAGES", "BACKENDS", "constraint_weight"]

STAGES = ("to",)
#: Total variance of the weighted constraint channels relative to the eigen-textures'.
CONSTRAINT_EMPHASIS = 16.0
BACKENDS = ("auto", "numpy")


def constraint_weight(z, c, emphasis=CONSTRAINT_EMPHASIS):
    """w such that w^2 * total variance of c (N, m) is `emphasis` times the total variance of z (N, k)."""
    vz, vc = float(np.var(z, axis=0).sum()), float(np.var(c, axis=0).sum())
    return float(np.sqrt(emphasis * vz / vc)) if vc > 0 else 1.0


def _check_geometry(sample_hw, size, sample_at, cset_size):
    (h, w), (H, W), (x, y) = sample_hw, size, sample_at
    if H < h or W < w:
        raise InputError(f"--size {W}x{H} is smaller than the sample ({w}x{h}); the output must contain it")
    if x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(f"the sample ({w}x{h} texels) placed at --sample-at {x},{y} does not fit in the "
                         f"output {W}x{H}; use x in 0..{W - w} and y in 0..{H - h}")
    if tuple(cset_size) != (H, W):
        raise InputError(f"the constraint images are {cset_size[1]}x{cset_size[0]} texels but --size is {W}x{H}; "
                         "they must be on the output's grid")


def enlarge(btf, cset, out, *, size, sample_at, stages="to", lambda_=20000.0, patch=8, seed=0,
            backend="auto", overwrite=False, progress=True):
    """Synthesize the whole sample's BTF at `out` (H, W = `size`); returns figures as a dict."""
    start = time.perf_counter()
    if stages not in STAGES:
        raise InputError(f"unknown --stages '{stages}'; this version builds {', '.join(STAGES)}")
    if backend not in BACKENDS:
        raise InputError(f"unknown --backend '{backend}'; choose one of {', '.join(BACKENDS)}")
    if not lambda_ >= 0 or patch < 2:
        raise InputError("--lambda must be >= 0 and --patch at least 2")
    _check_geometry((btf.height, btf.width), size, sample_at, cset.size)
    model = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, cset)
    k = btf.components
    z = np.asarray(btf.SV[:], np.float32).transpose(1, 2, 0)
    c_sample = model.evaluate(z.reshape(-1, k)).reshape(btf.height, btf.width, model.m)
    weight = constraint_weight(z.reshape(-1, k), c_sample.reshape(-1, model.m))
    targets, valid = model.targets(cset)
    sample = np.concatenate([z, weight * c_sample], axis=2).astype(np.float32)
    params = TOParams(patch=patch, lambda_=lambda_, seed=seed)
    X, history = texture_optimization(sample, weight * targets, valid, sample_at, k, params, progress=progress)
    provenance = {
        "stage": "enlarge",
        "stages": stages,
        "sample": str(btf.path),
        "constraints": cset.provenance,
        "n_constraints": len(cset),
        "sample_at": list(sample_at),
        "parameters": {"lambda": lambda_, "patch": patch, "levels": list(params.levels),
                       "iterations": list(params.iterations), "pca_dims": params.pca_dims,
                       "stride_fraction": params.stride_fraction, "constraint_emphasis": CONSTRAINT_EMPHASIS,
                       "constraint_weight": weight, "seed": seed, "backend": "numpy"},
        "btfdome_version": __version__,
    }
    with BTFWriter(out, btf.U, size, btf.view_dirs, btf.light_dirs, btf.eps, texel_pitch_mm=btf.texel_pitch_mm,
                   color_space=btf.color_space, provenance=provenance,
                   extra_attrs={"sample_at": list(sample_at)}, overwrite=overwrite) as writer:
        writer.SV[:] = np.ascontiguousarray(X[..., :k].transpose(2, 0, 1))
    return {
        "out": str(out),
        "stages": stages,
        "seconds": time.perf_counter() - start,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "to_changes": history,
        "constraint_weight": weight,
    }
