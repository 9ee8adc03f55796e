"""The paper's BTF enlargement (Algorithm 1), from a compressed sample and a constraint set.

1. Z = S V^T of the sample as a k-channel image; the constraint model gives
   the sample's own log constraint values log C_S(z) (Eq. 2 and Eq. 10).
2. Texture Optimization on I = [Z ; w log C_S] with targets w log C (the
   photographs), lambda pulling the constrained channels to them (Eq. 3).
3. `to+ps`: Statistical Synthesis once on the TO result. `full`: the
   correction learned on the held-out border (`synthesis.correction`), then
   rounds of Statistical Synthesis (after = PS(before)) and the constrained
   blend of before and after (Eqs. 4-6) until the relative change of the
   eigen-textures is below `tolerance`, at most `max_rounds` rounds; the
   correction and each round only where the border gains.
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

Weights from the data (docs/method.md): with `auto` (the default) the blend
noise of every constraint row is the RMS of the sample's own residual there
(photograph against the model of the sample's z, over the sample's texels).
The sample's border (`holdout`, its width a fraction of the sample's shorter
side) is held out: the inside is the sample of a synthesis of the sample's
region, run exactly as the outside is synthesized (the sample surrounded by
what is synthesized), and the border is compared with the measurement. Its
errors give alpha and beta (the mix of before and after with the least
error), the blend's prior (the error covariance of x0), the number of rounds
(rounds stop when the border's error stops falling) and the self-estimate
`estimated_abrdf_rmse` of the result.

Never a non-finite BTF: a blended texel that is not finite or left the
sample's range by more than `OUTSIDE_RANGE_FACTOR` times its width is reset
to its unconstrained mix x0 (counted, with a warning), and the result is
clipped to a box around the sample's range in which exp(U z) cannot overflow.

w scales the constraint channels so that their total variance over the
sample is CONSTRAINT_EMPHASIS times that of the eigen-textures, so that the
photographs guide the nearest-neighbour search (measured in docs/method.md:
emphasis 16 beats 1 on every constraint kind).
"""

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from btfcore import __version__
from btfcore.errors import InputError
from btfcore.memory import own_peak_rss_mb
from btfcore.progress import progress_bar
from btfcore.storage import check_output_path
from synthesis.blend import constrained_blend
from synthesis.btf import DEFAULT_TILE, BTFWriter
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import ConstraintSet
from synthesis.correction import (
    LEADING,
    LINEAR_WEIGHTS,
    RADIUS,
    VARIANCE_KEPT,
    corrected,
    describe_correction,
    fit_correction,
    fit_neighbour_correction,
    model_values,
    residual_map,
    residual_of,
)
from synthesis.evaluate import spectrum_distance
from synthesis.nearest import one_blas_thread
from synthesis.opencl import BACKENDS, backend_nearest
from synthesis.placement import check_placement, placement_correlation, search_window
from synthesis.self_estimate import photo_contrast, regression_outside
from synthesis.statistical import PSParams, SampleStatistics, impose_statistics
from synthesis.texture_optimization import TOParams, sample_passes, texture_optimization

log = logging.getLogger(__name__)

__all__ = [
    "enlarge",
    "EnlargeParams",
    "crop_constraints",
    "SCHEDULERS",
    "check_geometry",
    "STAGES",
    "BACKENDS",
    "FINAL_VOTES",
    "PRIORS",
    "AUTO",
    "DEFAULT_REFINE_PATCHES",
    "DEFAULT_BLEND_NOISE",
    "DEFAULT_ALPHA",
    "DEFAULT_BETA",
    "DEFAULT_HOLDOUT",
    "MAX_HOLDOUT",
    "constraint_weight",
    "texels_outside_sample",
    "abrdf_errors",
    "blend_noise_from_residuals",
    "sample_errors",
    "mix_weights",
    "band_gain",
    "error_covariance",
    "finite_box",
]

STAGES = ("to", "to+ps", "full")
#: How the last M-step of Texture Optimization sets a texel: the mean of its votes, or the best single vote.
FINAL_VOTES = ("mean", "select")
#: A weight given as this word is estimated from the inputs (docs/method.md).
AUTO = "auto"
#: The blend's prior around x0: the error covariance of x0 measured on the held-out border, or the sample's
#: eigen-texture variances (the fourth session's choice).
PRIORS = ("held-out", "sample")
#: Total variance of the weighted constraint channels relative to the eigen-textures'.
CONSTRAINT_EMPHASIS = 16.0
#: Algorithm 1 stops when the relative mean change of the eigen-textures in a round is below this.
DEFAULT_TOLERANCE = 1e-3
DEFAULT_MAX_ROUNDS = 3
#: The blend's weights of before (Texture Optimization) and after (Statistical Synthesis), Eq. 4, and the
#: photographs' noise: estimated from the inputs unless given as numbers.
DEFAULT_ALPHA = DEFAULT_BETA = DEFAULT_BLEND_NOISE = AUTO
#: Width of the sample's border held out for the weights and the self-estimate, as a fraction of the
#: sample's shorter side (0.125: the inner three quarters of each side are the held-out synthesis' sample).
DEFAULT_HOLDOUT = 0.125
#: At most this fraction may be held out: the inner half of each side is the held-out synthesis' sample.
MAX_HOLDOUT = 0.25
#: After the paper's levels, passes at full resolution with these smaller neighbourhoods (docs/method.md):
#: Kwatra's large-to-small neighbourhood sizes; they fit the photographs texel by texel.
DEFAULT_REFINE_PATCHES = TOParams.refine_patches
#: Above this condition number of the direction constraints, exact blending amplifies photo noise.
ILL_CONDITIONED = 100.0
#: The smallest blend noise `auto` gives (log radiance): a floor for photographs the basis fits exactly.
MIN_AUTO_NOISE = 1e-3
#: The smallest weight of before `auto` gives (alpha + beta = 1): EnlargeParams needs alpha > 0.
MIN_AUTO_ALPHA = 1e-3
#: Bounds on the weights (beyond them float32 arithmetic overflows; nothing useful lies there): lambda
#: (20000 by default), alpha and beta (their ratio is what matters), the photos' noise in log radiance.
MAX_LAMBDA, MAX_BLEND_WEIGHT, MAX_BLEND_NOISE = 1e9, 1e6, 100.0
#: A photograph whose level over the sample's texels (`photo_levels`) differs from what the sample predicts
#: by more than this factor either way is not taken or calibrated like the measurement, or not of its
#: constraint's directions, and the run warns (good photographs measured 0.954-1.046: docs/method.md).
PHOTO_LEVEL_FACTOR = 1.5
#: A result texel with an eigen-texture component beyond the sample's range [min, max] by more than this
#: times the range's width has left the sample's appearance (e.g. an exact blend amplifying photo noise).
OUTSIDE_RANGE_FACTOR = 1.0
#: Largest log radiance U z the clipping box allows: exp of it stays far below float32's largest (3.4e38).
MAX_LOG_RADIANCE = 60.0
#: The bound the sample's own range may reach when no wider box meets MAX_LOG_RADIANCE: exp(80) = 5.5e34
#: is still finite in float32 (which overflows above exp(88.7)).
FLOAT32_LOG_LIMIT = 80.0
#: `tile` auto: tiles above this many output texels (below, the whole output in memory: the tested
#: reference). Measured in docs/benchmarks.md: 1024x1024 in memory peaks near 4 GB.
AUTO_TILE_TEXELS = 1024 * 1024
#: Tile size (texels) of `tile` auto.
DEFAULT_TILE_SIZE = 512
#: `halo` auto: the finished texels a tile is pinned to are the patch at the coarsest level, 1/4
#: (an 8 x 8 patch there spans 32 texels), docs/method.md.
HALO_PATCHES = 4
#: Tiles are multiples of this, so that the output's chunks (at most DEFAULT_TILE) never straddle two tiles.
TILE_MULTIPLE = 16
#: dask schedulers that run the tiles as tasks (`enlarge(scheduler=...)`, `btfdome enlarge --scheduler`).
SCHEDULERS = ("synchronous", "threads")
#: A blend round is kept only where the held-out border's gain exceeds this many standard errors of it
#: (`band_gain`). Chosen on the design families (docs/method.md).
KEEP_MARGIN = 2.0
#: Texels per batch when decoding ABRDFs for the held-out errors (memory: batch x rows x 8 bytes).
DECODE_BATCH = 256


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


def abrdf_errors(U, eps, z, z_ref):
    """Per-texel ABRDF RMSE (n,) in linear radiance of eigen-texture vectors z (n, k) against z_ref (n, k),
    both decoded with U (n_views, n_lights, 3, k) as exp(U z) - eps (Eq. 11 before the mean over texels)."""
    rows = np.asarray(U, np.float64).reshape(-1, U.shape[-1])
    out = np.empty(len(z))
    for s in range(0, len(z), DECODE_BATCH):
        a = np.exp(np.asarray(z[s : s + DECODE_BATCH], np.float64) @ rows.T)
        b = np.exp(np.asarray(z_ref[s : s + DECODE_BATCH], np.float64) @ rows.T)
        out[s : s + DECODE_BATCH] = np.sqrt(((a - b) ** 2).mean(axis=1))
    return out


def blend_noise_from_residuals(photo, model_value, valid, floor=MIN_AUTO_NOISE):
    """Per-row blend noise (m,): the RMS over texels of log photograph (n, m) minus the model's value of the
    sample there (n, m), where `valid` (n, m); at least `floor` (log radiance). A row valid nowhere gets the
    RMS of all valid residuals."""
    r2 = np.where(valid, (np.asarray(photo, np.float64) - model_value) ** 2, 0.0)
    count = valid.sum(axis=0)
    overall = r2.sum() / max(count.sum(), 1)
    rms = np.sqrt(np.where(count > 0, r2.sum(axis=0) / np.maximum(count, 1), overall))
    return np.maximum(rms, floor)


def mix_weights(e_before, e_after, floor=MIN_AUTO_ALPHA):
    """(alpha, beta) with alpha + beta = 1 minimizing the mean |alpha e_before + beta e_after|^2 over the
    errors (n, k) of the two estimates (correlated errors allowed); alpha at least `floor`."""
    d = e_before - e_after
    dd = float((d * d).sum())
    t = 1.0 if dd == 0 else float(-(e_after * d).sum() / dd)
    t = min(max(t, floor), 1.0)
    return t, 1.0 - t


def error_covariance(e):
    """Second-moment matrix (k, k) of errors e (n, k), shrunk towards its diagonal by k / (n + k)."""
    n, k = e.shape
    c = e.T @ e / max(n, 1)
    s = k / (n + k)
    return (1.0 - s) * c + s * np.diag(np.diag(c))


def finite_box(U, z_sample, factor=OUTSIDE_RANGE_FACTOR, max_log=MAX_LOG_RADIANCE):
    """Per-component bounds (low (k,), high (k,)): the sample's range widened by `factor` times its width on
    each side, narrowed (towards the range itself) until every row of U (.., k) gives |U z| <= `max_log` in
    the box, so exp(U z) is finite for every z in it. The range itself (the sample's texels are pinned, so
    the box must hold them) is accepted up to FLOAT32_LOG_LIMIT: the box's corners combine every
    component's extreme, so their bound lies far above the sample's own radiance (a 32x32 metal sample at
    the full dome1: 60.2 against its texels' 9.8)."""
    rows = np.asarray(U, np.float64).reshape(-1, U.shape[-1])
    flat = np.asarray(z_sample, np.float64).reshape(-1, rows.shape[1])
    low, high = flat.min(axis=0), flat.max(axis=0)
    for f in (factor, factor / 2, 0.0):
        lo, hi = low - f * (high - low), high + f * (high - low)
        bound = np.abs(rows @ ((lo + hi) / 2)) + np.abs(rows) @ ((hi - lo) / 2)
        if bound.max(initial=0.0) <= max_log:
            return lo, hi
    if bound.max() <= FLOAT32_LOG_LIMIT:
        return lo, hi
    own = max(float(np.abs(flat[s : s + DECODE_BATCH] @ rows.T).max()) for s in range(0, len(flat), DECODE_BATCH))
    if own > max_log:
        raise InputError(
            f"the sample's own radiance reaches exp({own:.0f}): its eigen-textures are damaged; compress the "
            "sample again"
        )
    raise InputError(
        f"the sample's eigen-texture ranges allow radiance up to exp({bound.max():.0f}), beyond float32 (its own "
        f"texels reach exp({own:.0f})): compress the sample with fewer components"
    )


def _pin(z, sample_z, sample_at):
    x, y = sample_at
    z[y : y + sample_z.shape[0], x : x + sample_z.shape[1]] = sample_z


def _region(a, at, hw):
    x, y = at
    return a[y : y + hw[0], x : x + hw[1]]


class _Problem:
    """One synthesis: sample z (h, w, k) placed at `at` in an output of `size`, with the constraints' log
        photographs (H, W, m), validity, blend targets, TO targets, the rows' blend noise (m,), and the texels'
        flat indices into the constraint set's grid (per-texel operator) or None; `box` (low, high) (k,) bounds
    a blended texel may not leave."""

    #: what the log calls this synthesis beside the whole output's (a tile's names it)
    name = ""

    def __init__(self, model, z, at, photos, valid, to_targets, noise_setting, texels, box):
        h, w, k = z.shape
        self.z, self.at, self.box = z, at, box
        self.size = photos.shape[:2]
        self.texels = texels
        inside = None if texels is None else _region(texels.reshape(self.size), at, (h, w)).ravel()
        self.c_sample = model.evaluate(z.reshape(-1, k)).reshape(h, w, model.m).astype(np.float32)
        own = self.c_sample if inside is None else model.evaluate(z.reshape(-1, k), inside).reshape(h, w, model.m)
        self.valid = valid.copy()
        # the photographs, the sample's own values and their validity at the sample's texels: (h w, m) each
        here = (
            _region(photos, at, (h, w)).reshape(-1, model.m),
            own.reshape(-1, model.m),
            _region(valid, at, (h, w)).reshape(-1, model.m),
        )
        if noise_setting == AUTO:
            self.noise = blend_noise_from_residuals(*here)
        else:
            self.noise = np.full(model.m, float(noise_setting))
        self.sample_error = sample_errors(*here).reshape(h, w)
        self.levels = photo_levels(*here)
        _pin(self.valid, np.ones(self.c_sample.shape, bool), at)
        self.targets = photos.copy()
        _pin(self.targets, own, at)
        self.to_targets = to_targets.copy()
        _pin(self.to_targets, self.c_sample, at)

    known = rng = None

    def pin(self, a):
        """Set the sample's texels of `a` (H, W, k) to the sample."""
        _pin(a, self.z, self.at)

    def free(self):
        """The texels that are synthesized, not pinned: flat (H * W,) bool."""
        mask = np.ones(self.size, bool)
        _pin(mask, np.zeros(self.z.shape[:2], bool), self.at)
        return mask.ravel()


class _TileProblem:
    """The synthesis of one tile's window (H, W): the whole sample z (h, w, k) as the source, its own
    constraint values `c_sample` (h, w, m), the window's log photographs, validity and TO targets
    (H, W, m), `texels` as for `_Problem` (into the window's grid), and the texels that are kept: `mask`
    (H, W) bool with their values `known_z` (H, W, k) (finished neighbours and the sample's part in the
    window). The known texels' targets are their own constraint values, as the sample's are in
    `_Problem`. `noise` (m,) and `box` are the whole output's, from the sample; `name` the tile's, for the
    log."""

    def __init__(self, model, z, c_sample, photos, valid, to_targets, noise, texels, box, known_z, mask, rng, name):
        self.z, self.c_sample, self.at, self.box, self.name = z, c_sample, None, box, name
        self.size = photos.shape[:2]
        self.texels, self.noise, self.rng = texels, noise, rng
        self.known_z, self.mask = known_z, mask
        flat = mask.ravel()
        kz = known_z.reshape(-1, z.shape[-1])[flat]
        own = model.evaluate(kz, None if texels is None else texels[flat]).astype(np.float32)
        self.nominal_known = model.evaluate(kz).astype(np.float32)
        self.valid = valid
        self.valid[mask] = True
        self.targets = photos
        self.targets[mask] = own
        self.to_targets = to_targets if to_targets is not photos else photos.copy()
        self.to_targets[mask] = self.nominal_known

    def known(self, weight):
        """Texture Optimization's kept texels: values (H, W, k + m) [z ; weight c(z)] and the mask."""
        values = np.zeros(self.size + (self.z.shape[-1] + self.c_sample.shape[-1],), np.float32)
        values[..., : self.z.shape[-1]] = self.known_z
        values[self.mask, self.z.shape[-1] :] = weight * self.nominal_known
        return values, self.mask

    def pin(self, a):
        a[self.mask] = self.known_z[self.mask]

    def free(self):
        return ~self.mask.ravel()


def photo_levels(photo, model_value, valid):
    """Per constraint (m / 3,): the median over the sample's texels and the constraint's three rows of log
    photograph (n, m) minus the model's log value of the sample there (n, m), where `valid` (n, m); NaN
    where none is valid. exp of it is the photograph's level relative to the sample: 1 for a photograph
    taken and calibrated like the measurement."""
    diff = np.where(valid, np.asarray(photo, np.float64) - model_value, np.nan).reshape(len(photo), -1, 3)
    levels = np.full(diff.shape[1], np.nan)
    for i in range(diff.shape[1]):
        seen = diff[:, i][np.isfinite(diff[:, i])]
        if seen.size:
            levels[i] = np.median(seen)
    return levels


def sample_errors(photo, model_value, valid):
    """Per-texel RMS (n,) over the valid rows (n, m) of the linear-radiance residual exp(log photograph) -
    exp(the model's log value of the sample) (both (n, m)): the sample's own error (compression, photo
    noise) at the constraints' rows, per texel as Eq. 11 takes it. The mean over the texels that have a
    valid row where a texel has none."""
    a = np.where(valid, (np.exp(np.asarray(photo, np.float64)) - np.exp(np.asarray(model_value, np.float64))) ** 2, 0)
    count = valid.sum(axis=1)
    rms = np.sqrt(a.sum(axis=1) / np.maximum(count, 1))
    return np.where(count > 0, rms, rms[count > 0].mean() if np.any(count > 0) else 0.0)


class _Plan(NamedTuple):
    """What stages `full` does after Texture Optimization: the correction learned on the held-out border
    (`_learn_correction`'s dict, or None: none) and per round of Statistical Synthesis and blend
    the weights (alpha, beta, prior)."""

    correction: object
    rounds: list


def _synthesize(problem, model, stages, settings, plan, nearest, progress, band=None, keep=None):
    """Run the stages on `problem`. `plan`: the `_Plan` to follow, a function returning it (called once
    Texture Optimization is done: the held-out border may run meanwhile), or None to derive it from
    `band` = (mask (H, W) bool of held-out texels, their true z (n, k), (n,) bool marking the held-out
    texels' first half). Returns the result (H, W, k), figures (with `band`: the band's per-texel errors of
    the result, cross-fitted for the correction and the blend) and the `_Plan` followed.
    `keep(stage, result)`, with stages "full": called with the results that stages "to" and "to+ps" would
    return."""
    z, at = problem.z, problem.at
    H, W = problem.size
    k = z.shape[-1]
    weight = constraint_weight(z.reshape(-1, k), problem.c_sample.reshape(-1, model.m))
    sample = np.concatenate([z, weight * problem.c_sample], axis=2).astype(np.float32)
    params = settings["to_params"]
    known = None if problem.known is None else problem.known(weight)
    X, history = texture_optimization(
        sample,
        weight * problem.to_targets,
        problem.valid,
        at,
        k,
        params,
        nearest=nearest,
        progress=progress,
        known=known,
        passes=settings.get("passes"),
        rng=problem.rng,
    )
    result = np.ascontiguousarray(X[..., :k])
    info = {
        "weight": weight,
        "to_changes": history,
        "round_changes": [],
        "reset": 0,
        "uncorrected": 0,
        "band": {},
        "band_errors": None,
    }
    err = None
    if band is not None:
        err = settings["errors"](result[band[0]], band[1])
        info["band"]["to"] = float(err.mean())
        info["band_errors"] = info["band_to_errors"] = err
    if stages == "to":
        return result, info, _Plan(None, [])
    if keep is not None:
        keep("to", result)
    if callable(plan):
        plan = plan()
    stats = settings.get("stats") or SampleStatistics(z, settings["ps_params"])
    if stages == "to+ps":
        result = impose_statistics(result, stats, progress=progress)
        problem.pin(result)
        if band is not None:
            info["band_errors"] = settings["errors"](result[band[0]], band[1])
            info["band"]["to+ps"] = float(info["band_errors"].mean())
        return result, info, _Plan(None, [])
    free = problem.free()  # the pinned texels' blend would be overwritten by the sample
    to_result = None if keep is None else result.copy()
    if band is not None:
        correction, err = _learn_correction(problem, model, result, band, err, settings)
        if correction is not None:
            info["band"]["correction"] = float(err.mean())
    else:
        correction = plan.correction
        if correction is not None:
            before = result.copy()
            values = model_values(model, before, problem.texels)
            info["uncorrected"] = _apply_correction(problem, result, free, correction, values)
            blur = _photo_blur(problem, model, values, result)
            info["photo_blur"] = list(blur)
            if blur[1] > blur[0]:
                # a blurrier output: Texture Optimization's result, without the rounds learned after the correction
                info["uncorrected"], info["sharpness_refused"] = 0, 1
                if keep is not None:
                    keep("to+ps", _pinned(problem, impose_statistics(before, stats, progress=False)))
                return before, info, _Plan(None, [])
    if correction is not None and keep is not None:
        # stages to+ps: Statistical Synthesis of Texture Optimization's result, not of the corrected one
        keep("to+ps", _pinned(problem, impose_statistics(to_result, stats, progress=False)))
        keep = None
    rounds = settings["max_rounds"] if plan is None else len(plan.rounds)
    used, ever_reset = [], None  # ever_reset: the free texels a blend round reset, (n free,) bool
    flat_band = None if band is None else band[0].ravel()
    for r in progress_bar(range(rounds), desc="PS + blend rounds", enabled=progress and rounds > 0, unit="round"):
        after = impose_statistics(result, stats, progress=False)
        if keep is not None and r == 0:
            keep("to+ps", _pinned(problem, after))
        if band is not None:
            # cross-fitted: each half of the band blended with the weights measured on the other half
            first = band[2]
            new_err = np.empty(len(first))
            for fit, test in ((first, ~first), (~first, first)):
                rows, _ = _blend(
                    problem,
                    model,
                    result,
                    after,
                    flat_band,
                    settings["weights"](result, after, band, fit),
                    settings["rcond"],
                )
                new_err[test] = settings["errors"](rows[test], band[1][test])
            if not _keep_round(err, new_err, band[0], settings["to_params"].patch, f"round {r + 1}"):
                break  # the held-out border shows no gain beyond its own noise: stop before this round
            err = new_err
        weights = settings["weights"](result, after, band, None) if plan is None else plan.rounds[r]
        blended, reset = _blend(problem, model, result, after, free, weights, settings["rcond"])
        new = result.copy()
        new.reshape(-1, k)[free] = blended
        problem.pin(new)
        ever_reset = reset if ever_reset is None else ever_reset | reset
        info["reset"] = int(ever_reset.sum())  # texels reset in any round, each once
        used.append(weights)
        info["round_changes"].append(float(np.abs(new - result).mean() / max(np.abs(result).mean(), 1e-12)))
        result = new
        if info["round_changes"][-1] < settings["tolerance"]:
            break
    if keep is not None and rounds == 0:
        keep("to+ps", _pinned(problem, impose_statistics(result, stats, progress=False)))
    if band is not None:
        info["band"]["full"] = float(err.mean())
    info["band_errors"] = err
    return result, info, _Plan(correction, used)


def _learn_correction(problem, model, result, band, err, settings):
    """Fit both corrections (`synthesis.correction`: the linear one and the nearest-neighbour one) on the
    held-out border of `result` (H, W, k) with band errors `err` (n,) and combine them: w linear + (1 - w)
    nearest-neighbour, w from LINEAR_WEIGHTS (0 and 1: either alone) with the smallest cross-fitted mean
    error on the border (stacking: the weight of two cross-fitted predictors chosen on their predictions).
    It is kept when its gain passes `_keep_round`: then the border's texels of `result` become their
    cross-fitted corrections (in place). Returns ({"linear_weight": w, "K", "ridge", "model", "neighbours",
    "leading", "dimensions"}: "K" None when w is 0, "model" None when w is 1, "dimensions" the principal
    components the nearest-neighbour search runs in; or None; the border's errors after it)."""
    mask, truth, first = band
    rows, cols = np.nonzero(mask)
    x = result[mask].astype(np.float64)
    r = residual_map(model, result, problem.targets, problem.valid, problem.texels)
    K, ridge, cross = fit_correction(r, rows, cols, truth - x, first)
    nn, neighbours, nn_cross = fit_neighbour_correction(r, result, rows, cols, truth - x, first)
    log.info(
        "held-out border: the nearest-neighbour correction searches the border's texels in %d principal "
        "components of their %d features (3 x 3 residuals and leading eigen-texture components; %g%% of the "
        "variance)",
        *(*nn.basis.shape[::-1], 100 * VARIANCE_KEPT),
    )
    best = None  # (errors (n,), w, the border's corrected x (n, k)) of the least mean error so far
    for w in LINEAR_WEIGHTS:
        new = _within_box(x + _combined(w, lambda: cross, lambda: nn_cross), x, problem.box)[0]
        e = settings["errors"](new, truth)
        log.info(
            "held-out border: %g x the linear correction (ridge %.3g) + %g x the nearest-neighbour one (%d "
            "neighbours), cross-fitted: mean ABRDF RMSE %.4g",
            *(w, ridge, 1 - w, neighbours, float(e.mean())),
        )
        if best is None or e.mean() < best[0].mean():
            best = (e, w, new)
    new_err, w, new = best
    correction = {
        "linear_weight": w,
        "K": K if w > 0 else None,
        "ridge": ridge,
        "model": nn if w < 1 else None,
        "neighbours": neighbours,
        "leading": min(LEADING, result.shape[-1]),
        "dimensions": nn.basis.shape[1],
    }
    name = "the " + describe_correction(_correction_record(correction))
    if not _keep_round(err, new_err, mask, settings["to_params"].patch, name):
        return None, err
    result[mask] = new
    return correction, new_err


def _combined(w, linear, neighbours):
    """w linear() + (1 - w) neighbours() of two corrections given as functions: only the one of weight 1
    computed (and returned as it is) when w is 1 or 0."""
    if w == 1:
        return linear()
    if w == 0:
        return neighbours()
    return w * linear() + (1 - w) * neighbours()


def _apply_correction(problem, result, free, correction, values):
    """Add the border's correction (`_learn_correction`'s) to the free texels (flat bool (H W,)) of
    `result` (H, W, k) in place, from the constraint model's log values of `result` `values` (H, W, m); a
    texel it takes out of the box (or to a non-finite value) keeps its value. Returns the number kept so."""
    H, W, k = result.shape
    rows, cols = np.divmod(np.flatnonzero(free), W)
    r = residual_of(values, problem.targets, problem.valid)
    x = result[rows, cols].astype(np.float64)
    new = _combined(
        correction["linear_weight"],
        lambda: corrected(x, r, correction["K"], rows, cols),
        lambda: correction["model"].corrected(x, r, result, rows, cols),
    )
    new, reset = _within_box(new, x, problem.box)
    result[rows, cols] = new
    return int(reset.sum())


def _photo_blur(problem, model, values, after):
    """The blur measure of the output against its photographs, before and after a step: the
    `spectrum_distance` of the constraint model's log values at the photographs' rows of the output before
    (`values` (H, W, m)) and of `after` (H, W, k) from the log photographs (their valid texels; elsewhere
    `values`, in both) (docs/method.md, "The sharpness rule"). Returns (before's, after's) in decades."""
    photos = np.where(problem.valid, problem.targets, values)
    blur = (spectrum_distance(values, photos), spectrum_distance(model_values(model, after, problem.texels), photos))
    log.info(
        "sharpness%s: the correction changes the output's blur measure against the photographs %.4f -> %.4f "
        "decades: %s",
        f" ({problem.name})" if problem.name else "",
        *blur,
        "applied" if blur[1] <= blur[0] else "not applied (it would blur the output)",
    )
    return blur


def _correction_record(correction):
    """The correction's description for the result and the provenance (JSON; docs/formats.md), or None."""
    if correction is None:
        return None
    w = correction["linear_weight"]
    linear = {"ridge": correction["ridge"], "radius": RADIUS}
    neighbours = {key: correction[key] for key in ("neighbours", "leading", "dimensions")} | {"radius": RADIUS}
    if w == 1:
        return {"kind": "linear", **linear}
    if w == 0:
        return {"kind": "neighbours", **neighbours}
    return {"kind": "combined", "linear_weight": w, **linear, **neighbours}


def _within_box(x, fallback, box):
    """x (n, k) with the rows that are not finite or leave `box` (low (k,), high (k,)) set to `fallback`'s;
    and which they were, (n,) bool."""
    low, high = box
    bad = ~np.isfinite(x).all(axis=1) | np.any((x < low) | (x > high), axis=1)
    x[bad] = fallback[bad]
    return x, bad


def _check_placement(model, cset, photos, valid, c_sample, size, sample_at):
    """The photographs' agreement with the sample at `sample_at` (`synthesis.placement.check_placement`),
    searched within one sample size around it. `photos`, `valid`: the whole output's log photographs, or
    None (tiles): the window is read then."""
    rows, cols = search_window(size, c_sample.shape[:2], sample_at)
    if photos is None:
        photos, valid = model.targets(crop_constraints(cset, (rows, cols)))
    else:
        photos, valid = photos[rows, cols], valid[rows, cols]
    x, y = sample_at
    found = placement_correlation(photos, valid, c_sample, (x - cols.start, y - rows.start))
    advice = "are they of this material, rectified with this sample?"
    return check_placement(found, c_sample.shape[:2], sample_at, (cols.start, rows.start), "the photographs", advice)


def _level_warnings(levels, cset):
    """One warning per constraint whose photograph's level (log, per constraint) lies beyond
    PHOTO_LEVEL_FACTOR of the sample's prediction."""
    out = []
    for i, d in enumerate(levels):
        if np.isfinite(d) and abs(d) > np.log(PHOTO_LEVEL_FACTOR):
            out.append(
                f"constraint {i} ({cset.constraints[i].describe()}): its photograph is {np.exp(d):.3g} times as "
                "bright as the sample predicts at the sample's texels; is it exposed and calibrated like the "
                "measurement, and of the directions its constraint names? (it misleads the synthesis)"
            )
    return out


def _pinned(problem, a):
    """A copy of `a` (H, W, k) with the sample's texels set to the sample."""
    a = a.copy()
    problem.pin(a)
    return a


def band_gain(err, new_err, mask, block):
    """The held-out texels' mean per-texel gain err - new_err (both (n,), the texels of `mask` (h, w) bool in
    raster order) and its standard error, from the means of tiles of about `block` x `block` texels on a
    grid over the mask: texels closer than a patch copy the same sample patches, so their gains are not
    independent. Only tiles wholly inside the mask count; tiles at most half the height and the width,
    halved until at least two fit (a narrow band: tiles as wide as the band)."""
    mask = np.asarray(mask, bool)
    h, w = mask.shape
    d = np.zeros((h, w))
    d[mask] = np.asarray(err, np.float64) - new_err
    by, bx = max(1, min(block, h // 2)), max(1, min(block, w))
    while True:
        ty, tx = h // by, w // bx
        inside = mask[: ty * by, : tx * bx].reshape(ty, by, tx, bx).all(axis=(1, 3))
        if inside.sum() >= 2 or by == bx == 1:
            break
        by, bx = max(1, by // 2), max(1, bx // 2)
    means = d[: ty * by, : tx * bx].reshape(ty, by, tx, bx).mean(axis=(1, 3))[inside]
    return float(d[mask].mean()), float(means.std(ddof=1) / np.sqrt(len(means)))


def _keep_round(err, new_err, mask, block, step):
    """Whether the held-out texels' errors (n,) before a round (`err`) and after it (`new_err`) show a gain
    larger than KEEP_MARGIN times its standard error (`band_gain`); `step` names it for the log."""
    gain, se = band_gain(err, new_err, mask, block)
    keep = gain > KEEP_MARGIN * se
    log.info(
        "held-out border: %s changes the mean ABRDF RMSE %.4g -> %.4g (gain %.3g, %.1f standard errors): %s",
        step,
        float(np.mean(err)),
        float(np.mean(new_err)),
        gain,
        gain / se if se > 0 else float("inf"),
        "kept" if keep else f"not kept (needs {KEEP_MARGIN:g})",
    )
    return keep


def _blend(problem, model, before, after, select, weights, rcond):
    """The constrained blend of before and after (H, W, k) at the texels `select` (flat bool, None: all):
    rows (n, k) float64, with texels that are not finite or left the sample's range by more than
    OUTSIDE_RANGE_FACTOR reset to x0; returns them and which were reset, (n,) bool."""
    alpha, beta, prior = weights
    k = before.shape[-1]
    pick = (lambda a: a.reshape(-1, a.shape[-1])) if select is None else (lambda a: a.reshape(-1, a.shape[-1])[select])
    b1, b2 = pick(before).astype(np.float64), pick(after).astype(np.float64)
    if prior is None and np.any(problem.noise > 0):
        prior = problem.z.reshape(-1, k).var(axis=0)  # the sample's variances; the exact blend stays Euclidean
    texels = problem.texels if problem.texels is None or select is None else problem.texels[select]
    x, _ = constrained_blend(
        b1, b2, model, pick(problem.targets), alpha, beta, pick(problem.valid), rcond, problem.noise, prior, texels
    )
    return _within_box(x, (alpha * b1 + beta * b2) / (alpha + beta), problem.box)


@dataclass(frozen=True)
class EnlargeParams:
    """The enlargement's parameters, checked when made (`InputError`, one line in the command line's words).

    `stages` one of STAGES; `lambda_` the control weight; `patch` the neighbourhood size (texels) and
    `refine_patches` the smaller ones of the full-resolution passes (decreasing, below `patch`, at least 2);
    `alpha`, `beta` and `blend_noise` numbers or `AUTO`; `holdout` the width of the sample's border held out,
    a fraction of its shorter side; `backend` one of BACKENDS. `btfdome enlarge`, `btfdome run` and Python
    callers all build one."""

    stages: str = "full"
    lambda_: float = 20000.0
    patch: int = 8
    refine_patches: tuple = DEFAULT_REFINE_PATCHES
    seed: int = 0
    backend: str = "auto"
    tolerance: float = DEFAULT_TOLERANCE
    max_rounds: int = DEFAULT_MAX_ROUNDS
    alpha: object = DEFAULT_ALPHA
    beta: object = DEFAULT_BETA
    blend_rcond: float = 0.0
    blend_noise: object = DEFAULT_BLEND_NOISE
    blend_prior: str = "held-out"
    holdout: float = DEFAULT_HOLDOUT
    final_vote: str = "mean"
    #: `AUTO` (tiles of DEFAULT_TILE_SIZE above AUTO_TILE_TEXELS output texels), 0 (the whole output in
    #: memory) or the tile size in texels (a multiple of TILE_MULTIPLE, at least 4 x `patch`)
    tile: object = AUTO
    #: texels of the finished neighbours above and left of a tile that its synthesis is pinned to, or
    #: `AUTO` (HALO_PATCHES x `patch`); `halo_texels` says which
    halo: object = AUTO

    def __post_init__(self):
        if self.final_vote not in FINAL_VOTES:
            raise InputError(f"unknown --final-vote '{self.final_vote}'; choose one of {', '.join(FINAL_VOTES)}")
        if self.stages not in STAGES:
            raise InputError(f"unknown --stages '{self.stages}'; choose one of {', '.join(STAGES)}")
        if self.blend_prior not in PRIORS:
            raise InputError(f"unknown --blend-prior '{self.blend_prior}'; choose one of {', '.join(PRIORS)}")
        if self.backend not in BACKENDS:
            raise InputError(f"unknown --backend '{self.backend}'; choose one of {', '.join(BACKENDS)}")
        patch = self.patch
        if isinstance(patch, bool) or not isinstance(patch, (int, np.integer)) or patch < 2:
            raise InputError(f"--patch must be a whole number of at least 2 texels, got {patch}")
        refine = tuple(int(p) for p in self.refine_patches)
        object.__setattr__(self, "refine_patches", refine)
        if any(not 2 <= p < patch for p in refine) or list(refine) != sorted(refine, reverse=True):
            given = ",".join(map(str, refine)) or "none"
            raise InputError(
                f"--refine-patches must be decreasing sizes from below --patch ({patch}) down to 2, got {given}"
                + (
                    " (the default): give --refine-patches none or smaller sizes"
                    if refine == DEFAULT_REFINE_PATCHES
                    else ""
                )
            )
        number = lambda v: (
            v if v == AUTO else (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None)
        )
        a, b, n = (number(v) for v in (self.alpha, self.beta, self.blend_noise))
        if a is None or b is None or n is None:
            raise InputError("--alpha, --beta and --blend-noise must be numbers or 'auto'")
        ranges = (
            (0 <= self.lambda_ <= MAX_LAMBDA, f"--lambda must lie in 0..{MAX_LAMBDA:g}, got {self.lambda_:g}"),
            (self.max_rounds >= 1, f"--max-rounds must be at least 1, got {self.max_rounds}"),
            (0 < self.tolerance < np.inf, f"--tolerance must be positive and finite, got {self.tolerance:g}"),
            (
                a == AUTO or 0 < a <= MAX_BLEND_WEIGHT,
                f"--alpha must be 'auto' or in (0, {MAX_BLEND_WEIGHT:g}], got {a}",
            ),
            (b == AUTO or 0 <= b <= MAX_BLEND_WEIGHT, f"--beta must be 'auto' or in 0..{MAX_BLEND_WEIGHT:g}, got {b}"),
            (0 <= self.blend_rcond < 1, f"--blend-rcond must lie in [0, 1), got {self.blend_rcond:g}"),
            (
                n == AUTO or 0 <= n <= MAX_BLEND_NOISE,
                f"--blend-noise must be 'auto' or in 0..{MAX_BLEND_NOISE:g}, got {n}",
            ),
            (0 <= self.holdout <= MAX_HOLDOUT, f"--holdout must lie in 0..{MAX_HOLDOUT:g}, got {self.holdout:g}"),
        )
        for ok, message in ranges:
            if not ok:
                raise InputError(message)
        if self.holdout == 0 and self.stages == "full" and (a == b == AUTO or self.blend_prior == "held-out"):
            needs = (
                ("--alpha or --beta as a number", a == b == AUTO),
                ("--blend-prior sample", self.blend_prior == "held-out"),
            )
            give = " and ".join(what for what, needed in needs if needed)
            raise InputError(
                "--alpha auto, --beta auto and --blend-prior held-out are measured on the held-out border: with "
                f"--holdout 0 give {give}"
            )
        if not 0 <= self.seed:
            raise InputError(f"seed {self.seed} must be 0 or more")
        tile = self.tile
        if tile != AUTO and (
            isinstance(tile, bool)
            or not isinstance(tile, (int, np.integer))
            or (tile != 0 and (tile < 4 * patch or tile % TILE_MULTIPLE))
        ):
            raise InputError(
                f"--tile must be 'auto', 0 (the whole output in memory) or a multiple of {TILE_MULTIPLE} of at "
                f"least 4 x --patch ({4 * patch}) texels, got {tile}"
            )
        halo = self.halo
        if halo != AUTO and (isinstance(halo, bool) or not isinstance(halo, (int, np.integer)) or halo < patch):
            raise InputError(
                f"--halo must be 'auto' or a whole number of at least --patch ({patch}) texels, got {halo}"
            )

    @property
    def halo_texels(self):
        """The halo in texels: the given one, or HALO_PATCHES x `patch` for `AUTO`."""
        return HALO_PATCHES * self.patch if self.halo == AUTO else int(self.halo)

    def unused_options(self):
        """The blend's options given other than their defaults that `stages` below `full` does not use,
        as command-line flags (a list; empty with `full`)."""
        if self.stages == "full":
            return []
        default = EnlargeParams()
        return [flag for name, flag in _BLEND_OPTIONS.items() if getattr(self, name) != getattr(default, name)]

    def tile_for(self, size):
        """The tile size for an output of `size` (H, W): 0 for the whole output in memory."""
        if self.tile == AUTO:
            return DEFAULT_TILE_SIZE if size[0] * size[1] > AUTO_TILE_TEXELS else 0
        return int(self.tile)

    def to_params(self):
        """Texture Optimization's parameters."""
        return TOParams(
            patch=self.patch,
            lambda_=self.lambda_,
            seed=self.seed,
            discrete_final=self.final_vote == "select",
            refine_patches=self.refine_patches,
        )


#: The `EnlargeParams` fields that only stages `full` uses (the rounds of Statistical Synthesis and blend).
_BLEND_OPTIONS = {
    "alpha": "--alpha",
    "beta": "--beta",
    "blend_noise": "--blend-noise",
    "blend_prior": "--blend-prior",
    "blend_rcond": "--blend-rcond",
    "max_rounds": "--max-rounds",
    "tolerance": "--tolerance",
}


def _weights_rule(alpha, beta, blend_prior):
    """The function `_synthesize` calls in each held-out round: (alpha, beta, prior) from the band's errors
    of before and after (both `auto`), or the given numbers (one given: the other is 1); the prior the error
    covariance of x0 on the band (`held-out`) or None (`sample`: the sample's variances)."""

    def weights(before, after, band, subset):
        e1 = before[band[0]].astype(np.float64) - band[1]
        e2 = after[band[0]].astype(np.float64) - band[1]
        if subset is not None:
            e1, e2 = e1[subset], e2[subset]
        a, b = mix_weights(e1, e2) if alpha == beta == AUTO else _fixed_weights(alpha, beta)
        prior = error_covariance((a * e1 + b * e2) / (a + b)) if blend_prior == "held-out" else None
        return a, b, prior

    return weights


def _fixed_weights(alpha, beta):
    """alpha and beta as numbers where at least one is given; the other, if `AUTO`, is 1."""
    return tuple(1.0 if v == AUTO else float(v) for v in (alpha, beta))


def _summary(values):
    values = np.asarray(values, np.float64)
    return {"min": float(values.min()), "median": float(np.median(values)), "max": float(values.max())}


def crop_constraints(cset, window):
    """The constraint set `cset` on the texels `window` (row slice, column slice) of its grid: views of its
    images, masks and direction maps."""
    rows, cols = window
    size = (len(range(*rows.indices(cset.size[0]))), len(range(*cols.indices(cset.size[1]))))
    cut = lambda a: None if a is None else a[rows, cols]
    return ConstraintSet(
        size,
        [
            replace(
                c,
                image=cut(c.image),
                mask=cut(c.mask),
                actual_view=cut(c.actual_view),
                actual_light=cut(c.actual_light),
            )
            for c in cset.constraints
        ],
        cset.provenance,
    )


def _chunk(tile):
    """The output's chunk side for tiles of `tile` texels: the largest multiple of TILE_MULTIPLE up to
    DEFAULT_TILE that divides it (a chunk never holds texels of two tiles)."""
    return max(c for c in range(TILE_MULTIPLE, min(tile, DEFAULT_TILE) + 1, TILE_MULTIPLE) if tile % c == 0)


class _Tiling:
    """Tiles (y0, y1, x0, x1) of `tile` texels in raster order over an output of `size` (H, W); each
    tile's window reaches `halo` texels above and left of it (further for a narrow last tile, so that a
    window has at least tile + halo texels where the output has them); `after[i]`: the earlier tiles its
    window overlaps, whose texels it is pinned to."""

    def __init__(self, size, tile, halo):
        H, W = size
        columns = -(-W // tile)
        self.tiles, self.windows, self.after = [], [], []
        for y0 in range(0, H, tile):
            for x0 in range(0, W, tile):
                y1, x1 = min(y0 + tile, H), min(x0 + tile, W)
                wy0, wx0 = max(0, min(y0, y1 - tile) - halo), max(0, min(x0, x1 - tile) - halo)
                self.tiles.append((y0, y1, x0, x1))
                self.windows.append((wy0, y1, wx0, x1))
                self.after.append(
                    [
                        r * columns + c
                        for r in range(wy0 // tile, y0 // tile + 1)
                        for c in range(wx0 // tile, x0 // tile + 1)
                        if (r, c) != (y0 // tile, x0 // tile)
                    ]
                )

    def __len__(self):
        return len(self.tiles)


def _synthesize_tiles(
    tiling, btf, cset, main, model, stages, settings, plan, nearest, progress, SV, sample_at, params, scheduler
):
    """Synthesize the output tile by tile into SV (k, H, W) (zarr): each tile's window with its finished
    neighbours and the sample's part in it kept (`_TileProblem`), the tile's texels clipped to the box and
    written. The sample's passes of Texture Optimization and its statistics are computed once. Returns
    the figures of `_synthesize` over all tiles (changes: texel-weighted means per step), the rounds'
    weights and the number of texels outside the sample's range."""
    z, k = main.z, main.z.shape[-1]
    h, w = z.shape[:2]
    x, y = sample_at
    weight = constraint_weight(z.reshape(-1, k), main.c_sample.reshape(-1, model.m))
    shared = {
        **settings,
        "passes": sample_passes(np.concatenate([z, weight * main.c_sample], axis=2), settings["to_params"]),
        "stats": None if stages == "to" else SampleStatistics(z, settings["ps_params"]),
    }
    low, high = (b.astype(np.float32) for b in main.box)
    results = [None] * len(tiling)
    lock = threading.Lock()
    bar = progress_bar(total=len(tiling), desc="tiles", enabled=progress, unit="tile")

    def run(i, *_after):
        (y0, y1, x0, x1), (wy0, wy1, wx0, wx1) = tiling.tiles[i], tiling.windows[i]
        window = (slice(wy0, wy1), slice(wx0, wx1))
        Hw, Ww = wy1 - wy0, wx1 - wx0
        known_z = np.zeros((Hw, Ww, k), np.float32)
        mask = np.ones((Hw, Ww), bool)
        mask[y0 - wy0 :, x0 - wx0 :] = False  # the window beyond the tile: finished neighbours
        if mask.any():
            known_z[mask] = np.asarray(SV[:, window[0], window[1]], np.float32).transpose(1, 2, 0)[mask]
        sy0, sy1, sx0, sx1 = max(wy0, y), min(wy1, y + h), max(wx0, x), min(wx1, x + w)
        if sy0 < sy1 and sx0 < sx1:
            known_z[sy0 - wy0 : sy1 - wy0, sx0 - wx0 : sx1 - wx0] = z[sy0 - y : sy1 - y, sx0 - x : sx1 - x]
            mask[sy0 - wy0 : sy1 - wy0, sx0 - wx0 : sx1 - wx0] = True
        figures = {"reset": 0, "uncorrected": 0, "to_changes": None, "round_changes": [], "texels": 0}
        if mask.all():
            result = known_z
        else:
            crop = crop_constraints(cset, window)
            tmodel = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, crop, model.operator)
            photos, valid = tmodel.targets(crop)
            to_targets = tmodel.first_order_targets(crop, z) if tmodel.per_texel else photos
            texels = np.arange(Hw * Ww) if tmodel.per_texel else None
            problem = _TileProblem(
                tmodel,
                z,
                main.c_sample,
                photos,
                valid,
                to_targets,
                main.noise,
                texels,
                main.box,
                known_z,
                mask,
                np.random.default_rng([params.seed, i]),
                f"tile {i + 1} of {len(tiling)}: rows {y0}-{y1 - 1}, columns {x0}-{x1 - 1}",
            )
            result, info, used = _synthesize(problem, tmodel, stages, shared, plan, nearest, False)
            free = int((~mask).sum())
            figures = {
                "reset": info["reset"],
                "uncorrected": info["uncorrected"],
                "sharpness_refused": info.get("sharpness_refused", 0),
                "to_changes": info["to_changes"],
                "round_changes": info["round_changes"],
                "texels": free,
                "used": used,
            }
        out = np.clip(result[y0 - wy0 :, x0 - wx0 :], low, high)
        figures["outside"] = texels_outside_sample(out, z)
        SV[:, y0:y1, x0:x1] = np.ascontiguousarray(out.transpose(2, 0, 1))
        results[i] = figures
        with lock:
            bar.update(1)

    with bar:
        if scheduler is None:
            for i in range(len(tiling)):
                run(i)
        else:
            import dask  # here, not at the top: a second's import that in-memory runs do not need

            tasks = []
            for i in range(len(tiling)):
                tasks.append(dask.delayed(run, pure=False)(i, *(tasks[j] for j in tiling.after[i])))
            dask.compute(*tasks, scheduler=scheduler)
    synthesized = [r for r in results if r["texels"]]

    def mean_over_tiles(rows):
        return float(np.dot([v for v, _ in rows], [c for _, c in rows]) / sum(c for _, c in rows))

    to_changes = (
        [
            [mean_over_tiles([(r["to_changes"][a][b], r["texels"]) for r in synthesized]) for b in range(len(level))]
            for a, level in enumerate(synthesized[0]["to_changes"])
        ]
        if synthesized
        else []
    )
    n_rounds = max((len(r["round_changes"]) for r in synthesized), default=0)
    round_changes = [
        mean_over_tiles([(r["round_changes"][j], r["texels"]) for r in synthesized if len(r["round_changes"]) > j])
        for j in range(n_rounds)
    ]
    # what the tiles did: the plan of a tile that applied the correction (the sharpness rule refuses it per tile)
    used = max(
        (r["used"] for r in synthesized),
        key=lambda u: (u.correction is not None, len(u.rounds)),
        default=_Plan(None, []),
    )
    info = {
        "weight": weight,
        "to_changes": to_changes,
        "round_changes": round_changes,
        "reset": int(sum(r["reset"] for r in results)),
        "uncorrected": int(sum(r["uncorrected"] for r in results)),
        "sharpness_refused": int(sum(r.get("sharpness_refused", 0) for r in results)),
        "synthesized_tiles": len(synthesized),
        "tiles": len(tiling),
    }
    return info, used, int(sum(r["outside"] for r in results))


def enlarge(
    btf,
    cset,
    out,
    *,
    size,
    sample_at,
    params=EnlargeParams(),
    operator=None,
    overwrite=False,
    progress=True,
    scheduler=None,
    snapshots=None,
):
    """Synthesize the whole sample's BTF at `out` (H, W = `size`) with `params` (an `EnlargeParams`);
    returns figures as a dict, with the self-estimate `estimated_abrdf_rmse` (linear radiance, Eq. 11 over
    the whole output) when `params.holdout` > 0.

    `operator`: the constraint operator (`synthesis.constraint_model.OPERATORS`), None for the set's own.
    `scheduler`: with tiles (`params.tile`), a dask scheduler (one of SCHEDULERS) that runs the tiles as
    dask tasks, each after the neighbours it is pinned to; None: one after the other in raster order.
    `snapshots`: {stage: path} for stages "to" and/or "to+ps", with stages "full" and the output in memory:
    also writes the BTFs those stages would write (the same eigen-textures, tested), from this run's own
    intermediate results, at the cost of writing them; their provenance names the run (`snapshot_of`).
    """
    if scheduler is not None and scheduler not in SCHEDULERS:
        raise InputError(f"unknown --scheduler '{scheduler}'; choose one of {', '.join(SCHEDULERS)}")
    start = time.perf_counter()
    p = params
    snapshots = dict(snapshots or {})
    if snapshots and (p.stages != "full" or set(snapshots) - {"to", "to+ps"} or p.tile_for(size)):
        raise InputError(
            "snapshots are the 'to' and 'to+ps' results of a 'full' run with the output in memory (tile 0), "
            f"got {sorted(snapshots)} of stages {p.stages!r}"
        )
    for path in snapshots.values():
        check_output_path(path, overwrite)
    stages, lambda_, patch, holdout, blend_noise = p.stages, p.lambda_, p.patch, p.holdout, p.blend_noise
    alpha, beta, blend_prior, blend_rcond = p.alpha, p.beta, p.blend_prior, p.blend_rcond
    check_geometry((btf.height, btf.width), size, sample_at, cset.size)
    nearest, backend_name = backend_nearest(p.backend)
    tile = p.tile_for(size)
    k = btf.components
    z = np.asarray(btf.SV[:], np.float32).transpose(1, 2, 0)
    h, w = z.shape[:2]
    x, y = sample_at
    inside = (slice(y, y + h), slice(x, x + w))
    if tile:
        # only the sample's region of the constraint set as a whole: the tiles crop their own windows
        inner = crop_constraints(cset, inside)
        model = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, inner, operator)
        photos, valid = model.targets(inner)
        texels = np.arange(h * w) if model.per_texel else None
        ho_photos, ho_valid, ho_texels = photos, valid, texels
        ho_first = lambda train: model.first_order_targets(inner, train)
    else:
        model = ConstraintModel(btf.U, btf.view_dirs, btf.light_dirs, btf.eps, cset, operator)
        photos, valid = model.targets(cset)
        texels = np.arange(size[0] * size[1]) if model.per_texel else None
        ho_photos, ho_valid = photos[inside], valid[inside]
        ho_texels = None if texels is None else np.ascontiguousarray(texels.reshape(size)[inside]).ravel()
        ho_first = lambda train: model.first_order_targets(cset, train)[inside]
    box = finite_box(btf.U, z)
    to_params = p.to_params()
    stats_params = PSParams()
    settings = {
        "to_params": to_params,
        "ps_params": stats_params,
        "max_rounds": p.max_rounds,
        "tolerance": p.tolerance,
        "rcond": blend_rcond,
        "errors": lambda a, b: abrdf_errors(btf.U, btf.eps, a, b),
        "weights": _weights_rule(alpha, beta, blend_prior),
    }
    warnings, notes = [], []
    if z.shape[2] >= z.shape[0] * z.shape[1] and stages == "full" and blend_noise == AUTO:
        notes.append(
            f"the sample's {z.shape[2]} components are as many as its {z.shape[0] * z.shape[1]} texels or more: "
            "they reproduce it exactly, so its residuals cannot measure the photographs' noise (the blend noise "
            f"'auto' stays at its floor {MIN_AUTO_NOISE:g}, close to the exact blend); compress the sample with "
            "fewer components than texels"
        )
    unused = p.unused_options()
    if unused:
        one = len(unused) == 1
        notes.append(
            f"{', '.join(unused)}: only --stages full uses {'it' if one else 'them'} (its rounds of Statistical "
            f"Synthesis and blend); {'it has' if one else 'they have'} no effect with --stages {stages}"
        )
    estimate, held, band_job = None, None, None
    if holdout > 0:
        # the border's width a multiple of the coarsest level's factor (TO resizes by that factor)
        step = max(to_params.levels)
        ring = max(step, int(round(holdout * min(h, w) / step)) * step)
        if holdout * min(h, w) < step / 2:
            notes.append(
                f"--holdout {holdout:g} is {holdout * min(h, w):.2g} texels of this sample; the held-out border "
                f"is {ring} texels, the narrowest (a multiple of the coarsest level's factor {step})"
            )
        if min(h, w) - 2 * ring < patch:
            smaller = "a smaller --holdout, or " if ring > step else ""
            raise InputError(
                f"the sample ({w}x{h} texels) is too small to hold out a border of {ring} texels and keep a "
                f"sample of at least --patch ({patch}) texels inside it (the border is at least {step} texels); "
                f"use {smaller}--holdout 0 (no self-estimate), or a smaller --patch"
            )
        log.info(
            "held-out border: %d texels wide (%d of the sample's %d texels), synthesized from the %dx%d inside",
            ring,
            h * w - (h - 2 * ring) * (w - 2 * ring),
            h * w,
            w - 2 * ring,
            h - 2 * ring,
        )
        train = np.ascontiguousarray(z[ring : h - ring, ring : w - ring])
        ho_to = ho_first(train) if model.per_texel else ho_photos
        problem = _Problem(model, train, (ring, ring), ho_photos, ho_valid, ho_to, blend_noise, ho_texels, box)
        mask = np.ones((h, w), bool)
        mask[ring : h - ring, ring : w - ring] = False
        held_texels = np.flatnonzero(mask)
        first = held_texels // w < h // 2  # the border's upper and lower halves cross-fit the weights
        band = (mask, z.reshape(-1, k)[held_texels].astype(np.float64), first)

        # With the output in memory the band runs beside the output's Texture Optimization, which does not
        # need the band's weights (the same numbers: each has its own seeded generator), both with one BLAS
        # thread (two threads of work on the cores already: BLAS's own would spin beside them, 10% more
        # CPU time). Before the tiles otherwise, whose point is bounded memory.
        def held_out():
            with nullcontext() if tile else one_blas_thread():
                return _synthesize(problem, model, stages, settings, None, nearest, progress and bool(tile), band)

        pool = ThreadPoolExecutor(1, thread_name_prefix="held-out-band")
        band_job = pool.submit(held_out)
        pool.shutdown(wait=False)
        if tile:
            band_job.result()
    main = _Problem(
        model,
        z,
        (0, 0) if tile else sample_at,
        photos,
        valid,
        model.first_order_targets(inner if tile else cset, z) if model.per_texel else photos,
        blend_noise,
        texels,
        box,
    )
    placement = _check_placement(model, cset, photos if not tile else None, valid, main.c_sample, size, sample_at)
    if placement["warning"]:
        warnings.append(placement["warning"])
    del placement["warning"]
    placement["levels"] = [float(np.exp(d)) if np.isfinite(d) else None for d in main.levels]
    log.info(
        "placement: correlation %s at --sample-at (best %s at %s); photographs' levels relative to the sample %s",
        *(f"{v:.3f}" if v is not None else "-" for v in (placement["correlation"], placement["best"])),
        placement["best_at"],
        ", ".join(f"{v:.3f}" if v is not None else "-" for v in placement["levels"]),
    )
    log.info(
        "blend noise per photograph row (%s): %.3g .. %.3g (log radiance)",
        "from the sample's residuals" if blend_noise == AUTO else "given",
        float(main.noise.min()),
        float(main.noise.max()),
    )
    warnings.extend(_level_warnings(main.levels, cset))
    # The sample's own error per texel (h, w): its compression error at every direction where `btfdome
    # compress` measured it, else its residual at the photographs' rows (a few directions only)
    measured = None if btf.compression_error is None else np.asarray(btf.compression_error[:], np.float64)
    if measured is not None and np.all(np.isfinite(measured)):
        sample_error, sample_error_from = measured, "compression"
    else:
        sample_error, sample_error_from = main.sample_error, "photographs"

    def plan_of():
        """The rounds' weights: the held-out border's (waiting for it), or the given ones for every round."""
        if band_job is not None:
            return band_job.result()[2]
        return _Plan(None, [(*_fixed_weights(alpha, beta), None)] * p.max_rounds) if stages == "full" else None

    condition = model.condition
    if stages == "full" and blend_rcond == 0 and np.all(main.noise == 0) and condition > ILL_CONDITIONED:
        warnings.append(
            f"the direction constraints are ill-conditioned (condition number {condition:.3g}): "
            "meeting them exactly amplifies noise in the photographs; consider --blend-noise auto "
            "(the default; docs/method.md)"
        )
    provenance = {"stage": "enlarge"}

    def writer_of(path, provenance):
        return BTFWriter(
            path,
            btf.U,
            size,
            btf.view_dirs,
            btf.light_dirs,
            btf.eps,
            texel_pitch_mm=btf.texel_pitch_mm,
            color_space=btf.color_space,
            provenance=provenance,
            extra_attrs={"sample_at": list(sample_at)},
            tile=_chunk(tile) if tile else DEFAULT_TILE,
            overwrite=overwrite,
        )

    def keep(stage, result):
        if stage not in snapshots:
            return
        snapshot = {
            "stage": "enlarge",
            "stages": stage,
            "snapshot_of": str(out),
            "sample": str(btf.path),
            "constraints": cset.provenance,
            "operator": model.operator,
            "sample_at": list(sample_at),
            "btfdome_version": __version__,
        }
        with writer_of(snapshots[stage], snapshot) as w:
            clipped = np.clip(result, box[0].astype(np.float32), box[1].astype(np.float32))
            w.SV[:] = np.ascontiguousarray(clipped.transpose(2, 0, 1))

    writer = writer_of(out, provenance)
    with writer:
        if tile:
            tiling = _Tiling(size, tile, p.halo_texels)
            info, used, outside_count = _synthesize_tiles(
                tiling,
                btf,
                cset,
                main,
                model,
                stages,
                settings,
                plan_of(),
                nearest,
                progress,
                writer.SV,
                sample_at,
                p,
                scheduler,
            )
        else:
            with nullcontext() if band_job is None else one_blas_thread():
                result, info, used = _synthesize(
                    main, model, stages, settings, plan_of, nearest, progress, keep=keep if snapshots else None
                )
            result = np.clip(result, box[0].astype(np.float32), box[1].astype(np.float32))
            outside_count = texels_outside_sample(result, z)
            writer.SV[:] = np.ascontiguousarray(result.transpose(2, 0, 1))
            del result
        if band_job is not None:
            _, held, plan = band_job.result()
            # the sample's own error adds to the held-out synthesis error (against the sample's z), texel by texel
            own = sample_error.ravel()[held_texels]
            # an output that refused the correction (the sharpness rule) is Texture Optimization's: so its estimate
            refused = info.get("sharpness_refused", 0) == info.get("synthesized_tiles", 1) > 0
            total = np.sqrt(held["band_to_errors" if refused else "band_errors"] ** 2 + own**2)
            # carried to the outside by its regression on the photographs' local contrast (synthesis.self_estimate)
            # (the whole output's photographs are in memory already without tiles, else read strip by strip)
            contrast = photo_contrast(
                (lambda rows: model.targets(crop_constraints(cset, (rows, slice(None)))))
                if tile
                else (lambda rows: (photos[rows], valid[rows])),
                size,
                model.m,
                btf.eps,
                patch + 1,
            )
            x_held = contrast[inside].ravel()[held_texels]
            outside_texels = np.ones(size, bool)
            outside_texels[inside] = False
            x_outside = float(contrast[outside_texels].mean()) if outside_texels.any() else float(x_held.mean())
            outside, slope = regression_outside(total, x_held, x_outside)
            n_in, n_all = h * w, size[0] * size[1]
            estimate = (n_in * sample_error.mean() + (n_all - n_in) * outside) / n_all
            log.info(
                "self-estimate: the held-out border's error is %.4g (its synthesis against the sample, with "
                "the sample's compression error); the photographs' local contrast is %.4g there and %.4g "
                "outside, and on the border the error %s %.3g per unit of contrast (least squares), so the "
                "outside's is estimated at %.4g; with the sample's own error %.4g on its texels: %.4g over the "
                "whole output",
                float(total.mean()),
                float(x_held.mean()),
                x_outside,
                "rises" if slope >= 0 else "falls",
                abs(slope),
                outside,
                float(sample_error.mean()),
                estimate,
            )
            if stages == "full" and not plan.rounds and not info.get("sharpness_refused"):
                notes.append(
                    "the held-out border was best without the blend (its first round did not lower the border's "
                    f"error by {KEEP_MARGIN:g} standard errors), so the result is Texture Optimization's"
                    + (" with the correction learned on the border" if plan.correction else "")
                )
        if info.get("sharpness_refused"):
            where = f"in {info['sharpness_refused']} of {info['synthesized_tiles']} tiles " if tile else ""
            notes.append(
                f"the correction learned on the held-out border was not applied {where}(it would have moved the "
                "output's power spectrum at the photographs' directions away from the photographs': blur, "
                'docs/method.md "The sharpness rule"); the result is Texture Optimization\'s'
                + (" there" if tile else "")
            )
        if info["uncorrected"]:
            warnings.append(
                f"{info['uncorrected']} texels that the correction learned on the held-out border would have "
                "taken out of the sample's appearance (not finite, or beyond the sample's range) kept Texture "
                "Optimization's value"
            )
        if info["reset"]:
            warnings.append(
                f"{info['reset']} blended texels left the sample's appearance (not finite, or an eigen-texture "
                f"component beyond the sample's range by more than {OUTSIDE_RANGE_FACTOR:g} times its width) and "
                "were reset to the unconstrained mix of before and after"
                + (
                    "; the exact blend amplified noise in the constraints, use --blend-noise auto (the default)"
                    if np.all(main.noise == 0)
                    else ""
                )
            )
        rounds = [{"alpha": a, "beta": b, "prior": "sample" if p is None else blend_prior} for a, b, p in used.rounds]
        correction = _correction_record(used.correction)
        if correction is not None and tile:
            correction["refused_tiles"] = info["sharpness_refused"]
        sharpness = {
            "photo_blur_before_after": info.get("photo_blur"),
            "refused": bool(info.get("sharpness_refused")),
        }
        self_estimate = None
        if held is not None:
            self_estimate = {
                "holdout": holdout,
                "border_texels": int(ring),
                "held_out_abrdf_rmse": held["band"],
                "sample_abrdf_rmse": float(sample_error.mean()),
                "sample_error_from": sample_error_from,
                "held_out_total_abrdf_rmse": float(total.mean()),
                "contrast": {"held_out": float(x_held.mean()), "outside": x_outside, "slope": slope},
                "estimated_abrdf_rmse_outside": outside,
                "estimated_abrdf_rmse": float(estimate),
            }
        blend = {"noise": _summary(main.noise), "noise_setting": blend_noise, "rounds": rounds}
        provenance.update(
            {
                "stages": stages,
                "sample": str(btf.path),
                "constraints": cset.provenance,
                "n_constraints": len(cset),
                "operator": model.operator,
                "sample_at": list(sample_at),
                "parameters": {
                    "lambda": lambda_,
                    "patch": patch,
                    "levels": list(to_params.levels),
                    "iterations": list(to_params.iterations),
                    "refine_patches": list(to_params.refine_patches),
                    "refine_first_iterations": to_params.refine_first_iterations,
                    "pca_dims": to_params.pca_dims,
                    "stride_fraction": to_params.stride_fraction,
                    "constraint_emphasis": CONSTRAINT_EMPHASIS,
                    "final_vote": p.final_vote,
                    "constraint_weight": info["weight"],
                    "ps_channels": stats_params.channels,
                    "ps_iterations": stats_params.iterations,
                    "alpha": alpha,
                    "beta": beta,
                    "tolerance": p.tolerance,
                    "max_rounds": p.max_rounds,
                    "blend_rcond": blend_rcond,
                    "blend_noise": blend_noise,
                    "blend_prior": blend_prior,
                    "holdout": holdout,
                    "seed": p.seed,
                    "backend": backend_name,
                },
                "correction": correction,
                "sharpness": sharpness,
                "blend": blend,
                "round_changes": info["round_changes"],
                "texels_reset": info["reset"],
                "texels_uncorrected": info["uncorrected"],
                "texels_outside_sample": outside_count,
                "self_estimate": self_estimate,
                "estimated_abrdf_rmse": None if estimate is None else float(estimate),
                "placement": placement,
                "tiling": {"tile": tile, "halo": p.halo_texels, "tiles": info["tiles"]} if tile else None,
                "btfdome_version": __version__,
            }
        )
    return {
        "out": str(out),
        "stages": stages,
        "seconds": time.perf_counter() - start,
        "peak_rss_mb": own_peak_rss_mb(),
        "to_changes": info["to_changes"],
        "round_changes": info["round_changes"],
        "constraint_weight": info["weight"],
        "backend": backend_name,
        "operator": model.operator,
        "tile": tile,
        "tiles": info["tiles"] if tile else 0,
        "correction": correction,
        "sharpness": sharpness,
        "blend": blend,
        "texels_reset": info["reset"],
        "texels_uncorrected": info["uncorrected"],
        "texels_outside_sample": outside_count,
        "estimated_abrdf_rmse": None if estimate is None else float(estimate),
        "self_estimate": self_estimate,
        "placement": placement,
        "warnings": warnings,
        "notes": notes,
    }
