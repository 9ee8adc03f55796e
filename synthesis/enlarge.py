"""The paper's BTF enlargement (Algorithm 1), from a compressed sample and a constraint set.

1. Z = S V^T of the sample as a k-channel image; the constraint model gives
   the sample's own log constraint values log C_S(z) (Eq. 2 and Eq. 10).
2. Texture Optimization on I = [Z ; w log C_S] with targets w log C (the
   photographs), lambda pulling the constrained channels to them (Eq. 3).
3. `to+ps`: Statistical Synthesis once on the TO result. `full`: rounds of
   Statistical Synthesis (after = PS(before)) and the constrained blend of
   before and after (Eqs. 4-6) until the relative change of the
   eigen-textures is below `tolerance`, at most `max_rounds` rounds.
4. The constraint channels are dropped; the result is a compressed BTF with
   the sample's U and the synthesized eigen-textures as SV. The texels where
   the sample lies are the sample's after every stage.

Inside the sample's region the photographs' targets are replaced by the
sample's own constraint values: the measured sample is the best knowledge
there, and so the pinned sample and the blend's constraints agree.

A set of uncorrected photographs with the exact per-texel operator
(`btfdome rectify --correction exact`): Texture Optimization compares the
photographs with the sample's constraint channels at the nominal
directions, so its targets are the photographs corrected to first order
(`ConstraintModel.first_order_targets`, computed here from the uncorrected
photo and the sample); the blend meets the uncorrected photographs through
the per-texel rows, with the sample's own values at its texels' actual
directions inside its region.

w scales the constraint channels so that their total variance over the
sample is CONSTRAINT_EMPHASIS times that of the eigen-textures, so that the
photographs guide the nearest-neighbour search (measured in docs/method.md:
emphasis 16 beats 1 on every constraint kind).
"""

import resource
import time

import numpy as np

from btfcore import __version__
from btfcore.errors import InputError
from btfcore.progress import progress_bar
from synthesis.blend import constrained_blend
from synthesis.btf import BTFWriter
from synthesis.constraint_model import ConstraintModel
from synthesis.opencl import BACKENDS, backend_nearest
from synthesis.statistical import PSParams, SampleStatistics, impose_statistics
from synthesis.texture_optimization import TOParams, texture_optimization

__all__ = [
    "enlarge",
    "check_parameters",
    "check_geometry",
    "STAGES",
    "BACKENDS",
    "FINAL_VOTES",
    "DEFAULT_REFINE_PATCHES",
    "DEFAULT_BLEND_NOISE",
    "DEFAULT_ALPHA",
    "DEFAULT_BETA",
    "constraint_weight",
    "texels_outside_sample",
]

STAGES = ("to", "to+ps", "full")
#: How the last M-step of Texture Optimization sets a texel: the mean of its votes, or the best single vote.
FINAL_VOTES = ("mean", "select")
#: Total variance of the weighted constraint channels relative to the eigen-textures'.
CONSTRAINT_EMPHASIS = 16.0
#: Algorithm 1 stops when the relative mean change of the eigen-textures in a round is below this.
DEFAULT_TOLERANCE = 1e-3
DEFAULT_MAX_ROUNDS = 3
#: The blend's weights of before (Texture Optimization) and after (Statistical Synthesis), Eq. 4: about the
#: inverse of their error variances (after's ABRDF errors are 1.3 to 1.8 times before's; docs/method.md).
DEFAULT_ALPHA, DEFAULT_BETA = 3.0, 1.0
#: After the paper's levels, passes at full resolution with these smaller neighbourhoods (docs/method.md):
#: Kwatra's large-to-small neighbourhood sizes; they fit the photographs texel by texel.
DEFAULT_REFINE_PATCHES = TOParams.refine_patches
#: Above this condition number of the direction constraints, exact blending amplifies photo noise.
ILL_CONDITIONED = 100.0
#: The blend's default: soft constraints with this noise (log radiance); 0 is the paper's exact constraint.
#: Soft 0.1 beat the exact blend in every row of the enlargement benchmark (docs/benchmarks.md).
DEFAULT_BLEND_NOISE = 0.1
#: Bounds on the weights (beyond them float32 arithmetic overflows; nothing useful lies there): lambda
#: (20000 by default), alpha and beta (their ratio is what matters), the photos' noise in log radiance.
MAX_LAMBDA, MAX_BLEND_WEIGHT, MAX_BLEND_NOISE = 1e9, 1e6, 100.0
#: A result texel with an eigen-texture component beyond the sample's range [min, max] by more than this
#: times the range's width has left the sample's appearance (e.g. an exact blend amplifying photo noise).
OUTSIDE_RANGE_FACTOR = 1.0


def constraint_weight(z, c, emphasis=CONSTRAINT_EMPHASIS):
    """w such that w^2 * total variance of c (N, m) is `emphasis` times the total variance of z (N, k)."""
    vz, vc = float(np.var(z, axis=0).sum()), float(np.var(c, axis=0).sum())
    return float(np.sqrt(emphasis * vz / vc)) if vc > 0 else 1.0


def texels_outside_sample(z, z_sample, factor=OUTSIDE_RANGE_FACTOR):
    """Number of texels of z (H, W, k) with a component farther than `factor` times the sample's range
    (z_sample (h, w, k), per component) outside that range. Row by row: memory O(W k)."""
    flat = z_sample.reshape(-1, z_sample.shape[-1])
    low, high = flat.min(axis=0), flat.max(axis=0)
    margin = factor * (high - low)
    return int(sum(np.any((row < low - margin) | (row > high + margin), axis=-1).sum() for row in z))


def check_geometry(sample_hw, size, sample_at, cset_size):
    """`InputError` unless the sample (h, w) placed at (x, y) fits in the output (H, W) and the constraint
    images (H, W) are on the output's grid."""
    (h, w), (H, W), (x, y) = sample_hw, size, sample_at
    if H < h or W < w:
        raise InputError(f"--size {W}x{H} is smaller than the sample ({w}x{h}); the output must contain it")
    if x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(
            f"the sample ({w}x{h} texels) placed at --sample-at {x},{y} does not fit in the "
            f"output {W}x{H}; use x in 0..{W - w} and y in 0..{H - h}"
        )
    if tuple(cset_size) != (H, W):
        raise InputError(
            f"the constraint images are {cset_size[1]}x{cset_size[0]} texels but --size is {W}x{H}; "
            "they must be on the output's grid"
        )


def _pin(z, sample_z, sample_at):
    x, y = sample_at
    z[y : y + sample_z.shape[0], x : x + sample_z.shape[1]] = sample_z


def _blend_rounds(
    z,
    z_sample,
    stats,
    model,
    targets,
    valid,
    sample_at,
    tolerance,
    max_rounds,
    alpha,
    beta,
    rcond,
    noise,
    progress,
    texels,
):
    """Algorithm 1's loop: before -> PS -> blend(before, after), until the change is below `tolerance`."""
    H, W, k = z.shape
    prior = z_sample.reshape(-1, k).var(axis=0) if noise > 0 else None
    changes = []
    for _ in progress_bar(range(max_rounds), desc="PS + blend rounds", enabled=progress, unit="round"):
        after = impose_statistics(z, stats, progress=False)
        blended, _ = constrained_blend(
            z.reshape(-1, k),
            after.reshape(-1, k),
            model,
            targets.reshape(-1, model.m),
            alpha,
            beta,
            valid.reshape(-1, model.m),
            rcond,
            noise,
            prior,
            texels,
        )
        new = blended.reshape(H, W, k).astype(np.float32)
        _pin(new, z_sample, sample_at)
        changes.append(float(np.abs(new - z).mean() / max(np.abs(z).mean(), 1e-12)))
        z = new
        if changes[-1] < tolerance:
            break
    return z, changes


def check_parameters(
    *,
    stages="full",
    lambda_=20000.0,
    patch=8,
    refine_patches=DEFAULT_REFINE_PATCHES,
    tolerance=DEFAULT_TOLERANCE,
    max_rounds=DEFAULT_MAX_ROUNDS,
    alpha=DEFAULT_ALPHA,
    beta=DEFAULT_BETA,
    blend_rcond=0.0,
    blend_noise=DEFAULT_BLEND_NOISE,
    final_vote="mean",
    seed=0,
):
    """`InputError` (one line, in the command line's words) for parameters `enlarge` cannot use; returns the
    refine patches as a tuple. `btfdome run` calls it on its configuration before the capture."""
    if final_vote not in FINAL_VOTES:
        raise InputError(f"unknown --final-vote '{final_vote}'; choose one of {', '.join(FINAL_VOTES)}")
    if stages not in STAGES:
        raise InputError(f"unknown --stages '{stages}'; choose one of {', '.join(STAGES)}")
    refine_patches = tuple(int(p) for p in refine_patches)
    if any(not 2 <= p < patch for p in refine_patches) or list(refine_patches) != sorted(refine_patches, reverse=True):
        raise InputError(
            f"--refine-patches must be decreasing sizes from below --patch ({patch}) down to 2, "
            f"got {','.join(map(str, refine_patches)) or 'none'}"
        )
    if (
        not 0 <= lambda_ <= MAX_LAMBDA
        or patch < 2
        or max_rounds < 1
        or not 0 < tolerance < np.inf
        or not (0 < alpha <= MAX_BLEND_WEIGHT and 0 <= beta <= MAX_BLEND_WEIGHT)
        or not 0 <= blend_rcond < 1
        or not 0 <= blend_noise <= MAX_BLEND_NOISE
    ):
        raise InputError(
            f"need 0 <= --lambda <= {MAX_LAMBDA:g}, --patch >= 2, at least one round, a positive "
            f"finite tolerance, 0 < --alpha <= {MAX_BLEND_WEIGHT:g}, 0 <= --beta <= "
            f"{MAX_BLEND_WEIGHT:g}, 0 <= --blend-rcond < 1 and 0 <= --blend-noise <= "
            f"{MAX_BLEND_NOISE:g}"
        )
    if not 0 <= seed:
        raise InputError(f"seed {seed} must be 0 or more")
    return refine_patches


def enlarge(
    btf,
    cset,
    out,
    *,
    size,
    sample_at,
    stages="full",
    lambda_=20000.0,
    patch=8,
    refine_patches=DEFAULT_REFINE_PATCHES,
    seed=0,
    backend="auto",
    tolerance=DEFAULT_TOLERANCE,
    max_rounds=DEFAULT_MAX_ROUNDS,
    alpha=DEFAULT_ALPHA,
    beta=DEFAULT_BETA,
    blend_rcond=0.0,
    blend_noise=DEFAULT_BLEND_NOISE,
    final_vote="mean",
    operator=None,
    overwrite=False,
    progress=True,
):
    """Synthesize the whole sample's BTF at `out` (H, W = `size`); returns figures as a dict.

    `operator`: the constraint operator (`synthesis.constraint_model.OPERATORS`), None for the set's own.
    """
    start = time.perf_counter()
    refine_patches = check_parameters(
        stages=stages,
        lambda_=lambda_,
        patch=patch,
        refine_patches=refine_patches,
        tolerance=tolerance,
        max_rounds=max_rounds,
        alpha=alpha,
        beta=beta,
        blend_rcond=blend_rcond,
        blend_noise=blend_noise,
        final_vote=final_vote,
        seed=seed,
    )
    check_geometry((btf.height, btf.width), size, sample_at, cset.size)
    nearest, backend_name = backend_nearest(backend)
    model = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, cset, operator)
    k = btf.components
    z = np.asarray(btf.SV[:], np.float32).transpose(1, 2, 0)
    c_sample = model.evaluate(z.reshape(-1, k)).reshape(btf.height, btf.width, model.m).astype(np.float32)
    weight = constraint_weight(z.reshape(-1, k), c_sample.reshape(-1, model.m))
    targets, valid = model.targets(cset)
    _pin(valid, np.ones(c_sample.shape, bool), sample_at)
    to_targets, texels = targets, None
    if model.per_texel:
        to_targets = model.first_order_targets(cset, z)
        texels = np.arange(size[0] * size[1])
        region = texels.reshape(size)[sample_at[1] : sample_at[1] + btf.height, sample_at[0] : sample_at[0] + btf.width]
        _pin(targets, model.evaluate(z.reshape(-1, k), region.ravel()).reshape(c_sample.shape), sample_at)
    _pin(to_targets, c_sample, sample_at)
    sample = np.concatenate([z, weight * c_sample], axis=2).astype(np.float32)
    params = TOParams(
        patch=patch, lambda_=lambda_, seed=seed, discrete_final=final_vote == "select", refine_patches=refine_patches
    )
    X, history = texture_optimization(
        sample, weight * to_targets, valid, sample_at, k, params, nearest=nearest, progress=progress
    )
    result = np.ascontiguousarray(X[..., :k])
    stats_params = PSParams()
    changes, warnings = [], []
    condition = model.condition
    if stages == "full" and blend_rcond == 0 and blend_noise == 0 and condition > ILL_CONDITIONED:
        warnings.append(
            f"the direction constraints are ill-conditioned (condition number {condition:.3g}): "
            "meeting them exactly amplifies noise in the photographs; consider --blend-noise "
            f"{DEFAULT_BLEND_NOISE} (the default; docs/method.md)"
        )
    if stages != "to":
        stats = SampleStatistics(z, stats_params)
        if stages == "to+ps":
            result = impose_statistics(result, stats, progress=progress)
            _pin(result, z, sample_at)
        else:
            result, changes = _blend_rounds(
                result,
                z,
                stats,
                model,
                targets,
                valid,
                sample_at,
                tolerance,
                max_rounds,
                alpha,
                beta,
                blend_rcond,
                blend_noise,
                progress,
                texels,
            )
    outside = texels_outside_sample(result, z)
    if outside:
        warnings.append(
            f"{outside} of {size[0] * size[1]} texels left the sample's appearance (an eigen-texture "
            f"component beyond the sample's range by more than {OUTSIDE_RANGE_FACTOR:g} times its "
            "width): the result is not trustworthy there"
            + (
                "; the exact blend amplified noise in the constraints, use --blend-noise "
                f"{DEFAULT_BLEND_NOISE} (the default)"
                if stages == "full" and blend_noise == 0
                else ""
            )
        )
    provenance = {
        "stage": "enlarge",
        "stages": stages,
        "sample": str(btf.path),
        "constraints": cset.provenance,
        "n_constraints": len(cset),
        "operator": model.operator,
        "sample_at": list(sample_at),
        "parameters": {
            "lambda": lambda_,
            "patch": patch,
            "levels": list(params.levels),
            "iterations": list(params.iterations),
            "refine_patches": list(params.refine_patches),
            "refine_first_iterations": params.refine_first_iterations,
            "pca_dims": params.pca_dims,
            "stride_fraction": params.stride_fraction,
            "constraint_emphasis": CONSTRAINT_EMPHASIS,
            "final_vote": final_vote,
            "constraint_weight": weight,
            "ps_channels": stats_params.channels,
            "ps_iterations": stats_params.iterations,
            "alpha": alpha,
            "beta": beta,
            "tolerance": tolerance,
            "max_rounds": max_rounds,
            "blend_rcond": blend_rcond,
            "blend_noise": blend_noise,
            "seed": seed,
            "backend": backend_name,
        },
        "round_changes": changes,
        "texels_outside_sample": outside,
        "btfdome_version": __version__,
    }
    with BTFWriter(
        out,
        btf.U,
        size,
        btf.view_dirs,
        btf.light_dirs,
        btf.eps,
        texel_pitch_mm=btf.texel_pitch_mm,
        color_space=btf.color_space,
        provenance=provenance,
        extra_attrs={"sample_at": list(sample_at)},
        overwrite=overwrite,
    ) as writer:
        writer.SV[:] = np.ascontiguousarray(result.transpose(2, 0, 1))
    return {
        "out": str(out),
        "stages": stages,
        "seconds": time.perf_counter() - start,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "to_changes": history,
        "round_changes": changes,
        "constraint_weight": weight,
        "backend": backend_name,
        "operator": model.operator,
        "texels_outside_sample": outside,
        "warnings": warnings,
    }
