"""Texture Optimization with a control term (Kwatra et al. 2005; the paper's Eq. 3).

Energy over an output X (H, W, C) synthesized from a sample S (h, w, C):
E(X) = sum over output patches p on a stride grid of w_p |x_p - s_NN(p)|^2
       + lambda sum over texels and constrained channels of |x_c - t_c|^2,
minimized coarse to fine (levels 1/4, 1/2, 1), then refined at full
resolution with smaller neighbourhoods (4x4, then 2x2: Kwatra's
large-to-small neighbourhood sizes per level), by alternating an E-step
(each output patch's nearest sample patch, over PCA-reduced patch vectors;
patches on a grid of spacing patch/4, as Kwatra's w/4)
and an M-step (each texel the weighted mean of the votes of the patches
covering it, pulled to the targets by lambda; with `discrete_final`, the
last M-step instead keeps, per texel, the one proposal that minimizes the
same energy: sharper, and better where many constraints identify the
texel, see docs/method.md). The robust weights
w_p = |x_p - s_NN(p)|^(r - 2) (r = 0.8, Kwatra's IRLS) are normalized to
mean 1 so that lambda keeps one meaning. The texels where the sample itself
lies (or a tile's finished neighbours) are set to their values after every
M-step; the patches that cover only such texels take no part in the E- and
M-steps (their votes would be overwritten, and at distance 0 from their own
sample patch they took over 99% of the robust weight).

Channels: the first `n_free` are free (the eigen-textures Z), the rest are
constrained channels with targets (the weighted log constraint images).
"""

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.linalg
from numpy.lib.stride_tricks import sliding_window_view

from btfcore.progress import progress_bar
from synthesis.kernels import vote
from synthesis.nearest import nearest_numpy

__all__ = [
    "TOParams",
    "texture_optimization",
    "sample_passes",
    "grid_positions",
    "schedule",
    "free_patches",
    "vote_reference",
]

#: Output patches whose full vectors are held at once while their features are computed.
QUERY_BATCH = 16384
#: Patches voted together: small enough that the output texels they touch stay in cache.
VOTE_CHUNK = 1024


@dataclass(frozen=True)
class TOParams:
    """Parameters of Texture Optimization; levels are downsampling factors, coarse first, each with `patch`;
    then passes at full resolution with the smaller `refine_patches` (empty: the paper's schedule only), the
    first of `refine_first_iterations` iterations, the others of one."""

    patch: int = 8
    levels: tuple = (4, 2, 1)
    iterations: tuple = (6, 4, 3)
    refine_patches: tuple = (4, 2)
    refine_first_iterations: int = 2
    refine_stride_fraction: float = 0.5
    lambda_: float = 20000.0
    channel_dims: int = 8
    pca_dims: int = 24
    robust_r: float = 0.8
    stride_fraction: float = 0.25
    discrete_final: bool = False
    max_candidates: int = 40000
    pca_samples: int = 4000
    seed: int = 0


def grid_positions(size, patch, stride):
    """Top-left corners 0, stride, ... covering [0, size) with patches, the last flush with the end."""
    pos = list(range(0, size - patch + 1, stride))
    if pos[-1] != size - patch:
        pos.append(size - patch)
    return np.array(pos)


def _resize(image, shape):
    h, w = shape
    if image.shape[:2] == (h, w):
        return image.astype(np.float32, copy=True)
    down = h < image.shape[0]
    out = cv2.resize(image.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)
    return out.reshape(h, w, -1)


class _Features:
    """PCA-reduced patch vectors: channels first reduced per texel, then whole patches."""

    def __init__(self, sample, patch, params, rng):
        self.patch = patch
        pixels = sample.reshape(-1, sample.shape[2]).astype(np.float64)
        mean = pixels.mean(axis=0)
        cov = np.cov(pixels - mean, rowvar=False, bias=True)  # bias: one texel (a 4x4 sample at 1/4) gives 0
        self.mean = mean.astype(np.float32)
        vals, vecs = np.linalg.eigh(cov)
        self.channels = vecs[:, np.argsort(vals)[::-1][: params.channel_dims]].astype(np.float32)
        reduced = self._reduce(sample)
        windows = sliding_window_view(reduced, (patch, patch), axis=(0, 1))
        n_y, n_x = windows.shape[:2]
        step = 1
        while (n_y // step) * (n_x // step) > params.max_candidates:
            step += 1
        ys, xs = np.meshgrid(np.arange(0, n_y, step), np.arange(0, n_x, step), indexing="ij")
        self.cand_y, self.cand_x = ys.ravel(), xs.ravel()
        vectors = windows[self.cand_y, self.cand_x].reshape(len(self.cand_y), -1)
        pick = rng.choice(len(vectors), min(len(vectors), params.pca_samples), replace=False)
        sub = vectors[pick].astype(np.float64)
        self.patch_mean = sub.mean(axis=0)
        cov = np.cov(sub - self.patch_mean, rowvar=False, bias=True)  # the same eigenvectors; one patch: 0
        dims = min(params.pca_dims, len(cov))
        # Only the leading eigenvectors (LAPACK's subset driver): their signs do not change distances.
        vals, vecs = scipy.linalg.eigh(cov, subset_by_index=(len(cov) - dims, len(cov) - 1))
        self.basis = vecs[:, np.argsort(vals)[::-1]].astype(np.float32)
        self.candidates = self._project(vectors)

    def _reduce(self, image):
        return (
            ((image.reshape(-1, image.shape[2]) - self.mean) @ self.channels)
            .reshape(image.shape[:2] + (self.channels.shape[1],))
            .astype(np.float32)
        )

    def _project(self, vectors):
        return (vectors - self.patch_mean.astype(np.float32)) @ self.basis

    def queries(self, image, gy, gx):
        """Features (n, dims) of the patches of `image` at (gy, gx), built in batches to bound memory."""
        windows = sliding_window_view(self._reduce(image), (self.patch, self.patch), axis=(0, 1))
        out = np.empty((len(gy), self.basis.shape[1]), np.float32)
        for start in range(0, len(gy), QUERY_BATCH):
            sl = slice(start, start + QUERY_BATCH)
            out[sl] = self._project(windows[gy[sl], gx[sl]].reshape(len(gy[sl]), -1))
        return out


def vote_reference(sample, cy, cx, gy, gx, weights, shape, patch):
    """Weighted mean of the sample patches at (cy, cx) pasted at (gy, gx): (H, W, C) and weight sum (H, W).
    The numpy reference of `synthesis.kernels.vote`, which Texture Optimization uses.

    For one offset inside the patch the target texels of all patches are
    distinct, so each offset is one gather (np.take on the flattened sample,
    into a reused buffer) and one scatter-add by flat index. Patches go in
    raster-ordered chunks of VOTE_CHUNK so that the texels they touch stay
    in cache (3x faster at 1024x1024 than all patches at once).
    """
    H, W = shape
    h, w, C = sample.shape
    flat = sample.reshape(-1, C)
    acc = np.zeros((H * W, C), np.float32)
    wsum = np.zeros(H * W, np.float32)
    wts = weights.astype(np.float32)
    src0, dst0 = cy * w + cx, gy * W + gx
    buf = np.empty((min(VOTE_CHUNK, len(gy)), C), np.float32)
    for start in range(0, len(gy), VOTE_CHUNK):
        sl = slice(start, start + VOTE_CHUNK)
        src, dst, wc = src0[sl], dst0[sl], wts[sl]
        b = buf[: len(src)]
        for dy in range(patch):
            for dx in range(patch):
                np.take(flat, src + (dy * w + dx), axis=0, out=b)
                b *= wc[:, None]
                acc[dst + (dy * W + dx)] += b
                wsum[dst + (dy * W + dx)] += wc
    acc /= np.maximum(wsum, 1e-12)[:, None]
    return acc.reshape(H, W, C), wsum.reshape(H, W)


def _select(sample, cy, cx, gy, gx, mean, wsum, target, valid, n_free, lambda_, patch):
    """Discrete M-step: per texel, the patch proposal that minimizes the same energy as the mean vote,
    wsum |z - mean|^2 + lambda |z_c - t|^2 over valid constrained channels: (H, W, C)."""
    best = mean.copy()
    best_energy = np.full(mean.shape[:2], np.inf, np.float32)
    lam = (lambda_ * valid).astype(np.float32)
    for dy in range(patch):
        for dx in range(patch):
            rows, cols = gy + dy, gx + dx
            z = sample[cy + dy, cx + dx]
            energy = wsum[rows, cols] * np.sum((z - mean[rows, cols]) ** 2, axis=1) + np.sum(
                lam[rows, cols] * (z[:, n_free:] - target[rows, cols]) ** 2, axis=1
            )
            better = energy < best_energy[rows, cols]
            best_energy[rows[better], cols[better]] = energy[better]
            best[rows[better], cols[better]] = z[better]
    return best


def schedule(params):
    """The passes [(level, iterations, patch, stride fraction)]: the levels with `patch`, then the
    full-resolution refinements (spacing patch/2: 1024x1024 within 4.5 times the 512x512 time)."""
    refine = [
        (1, params.refine_first_iterations if i == 0 else 1, p, params.refine_stride_fraction)
        for i, p in enumerate(params.refine_patches)
    ]
    return [
        (level, it, params.patch, params.stride_fraction) for level, it in zip(params.levels, params.iterations)
    ] + refine


def _control(target, valid, lambda_):
    """The control term of a pass, (lambda where valid (H, W, c), lambda t): constant over its iterations."""
    lam = lambda_ * valid.astype(np.float32)
    return lam, lam * target


def _apply_control(x, wsum, control, n_free):
    """M-step's control term on the constrained channels: (w x + lambda t) / (w + lambda) where valid, with
    `control` from `_control`."""
    lam, lam_target = control
    mixed = wsum[..., None] * x[..., n_free:]
    mixed += lam_target
    # texels no patch votes for (inside the kept ones, set after this) with no valid target: stay as they are
    mixed /= np.maximum(wsum[..., None] + lam, 1e-30)
    x[..., n_free:] = mixed


def _pass_patch(level_patch, s_shape, shape):
    """The neighbourhood size of a pass: `level_patch`, at most half the (resized) sample and the output,
    at least 2; 1 where a 2x2 neighbourhood would leave the sample a single candidate (a 2-texel side)."""
    patch = max(2, min(level_patch, s_shape[0] // 2, s_shape[1] // 2, shape[0], shape[1]))
    return patch if patch < min(s_shape) else max(1, min(s_shape) - 1)


def sample_passes(sample, params=TOParams()):
    """Per pass of `schedule(params)`: the sample resized (h', w', C), the pass's neighbourhood size and
    its PCA features, computed once for outputs (tiles) whose every side is at least the sample's; seeded
    by `params.seed`."""
    rng = np.random.default_rng(params.seed)
    h, w = sample.shape[:2]
    out = []
    for level, _, level_patch, _ in schedule(params):
        s_shape = (max(1, round(h / level)), max(1, round(w / level)))
        S = _resize(sample, s_shape)
        patch = _pass_patch(level_patch, s_shape, s_shape)
        out.append((S, patch, _Features(S, patch, params, rng)))
    return out


def _known_at(known, shape):
    """Known values (h, w, C) and their mask (h, w) at a level's `shape`: the area mean of the known
    texels, where more than half of a texel is known."""
    values, mask = known
    frac = _resize(mask[..., None].astype(np.float32), shape)[..., 0]
    summed = _resize(values * mask[..., None], shape)
    m = frac > 0.5
    return summed / np.maximum(frac, 1e-12)[..., None], m


def _kept_mask(shape, S, sy, sx, kept):
    """The texels (H, W) bool that `_keep` sets: the sample's rectangle, or the known mask."""
    if kept is not None:
        return kept[1]
    mask = np.zeros(shape, bool)
    mask[sy : sy + S.shape[0], sx : sx + S.shape[1]] = True
    return mask


def free_patches(kept_mask, gy, gx, patch):
    """Which patches at (gy, gx) cover at least one texel outside `kept_mask` (H, W) bool: (n,) bool.
    A patch inside the kept texels votes only for texels the M-step then sets to their kept values."""
    free = np.pad(~kept_mask, ((1, 0), (1, 0))).cumsum(axis=0).cumsum(axis=1)
    count = free[gy + patch, gx + patch] - free[gy, gx + patch] - free[gy + patch, gx] + free[gy, gx]
    return count > 0


def _keep(X, S, sy, sx, kept):
    """Set the kept texels of X: the sample S at (sy, sx), or the known (values, mask) of `_known_at`."""
    if kept is None:
        X[sy : sy + S.shape[0], sx : sx + S.shape[1]] = S
    else:
        X[kept[1]] = kept[0][kept[1]]


def texture_optimization(
    sample,
    target,
    valid,
    sample_at,
    n_free,
    params=TOParams(),
    nearest=nearest_numpy,
    progress=True,
    known=None,
    passes=None,
    rng=None,
):
    """Synthesize X (H, W, C) from `sample` (h, w, C) with targets (H, W, C - n_free) where `valid`.

    `sample_at` (x, y): where the sample lies in the output, its texels kept after every M-step. Or
    `known` = (values (H, W, C), mask (H, W) bool): the texels kept (a tile's finished neighbours and
    the sample's part in it), with `sample_at` None. `passes`: `sample_passes(sample, params)`, computed
    once for many tiles; `rng` then draws the first pass's random start. Returns X and the per-level
    lists of relative changes per iteration.
    """
    rng = np.random.default_rng(params.seed) if rng is None else rng
    H, W = target.shape[:2]
    h, w = sample.shape[:2]
    x0, y0 = sample_at if known is None else (0, 0)
    X = None
    history = []
    scheduled = schedule(params)
    for n_pass, (level, iterations, level_patch, stride_fraction) in enumerate(scheduled):
        shape = (max(1, round(H / level)), max(1, round(W / level)))
        s_shape = (max(1, round(h / level)), max(1, round(w / level)))
        if passes is None:
            S = _resize(sample, s_shape)
            patch = _pass_patch(level_patch, s_shape, shape)
            feats = _Features(S, patch, params, rng)
        else:
            S, patch, feats = passes[n_pass]
        T = _resize(target, shape)
        V = _resize(valid.astype(np.float32), shape) > 0.5
        sy = min(round(y0 / level), shape[0] - s_shape[0])
        sx = min(round(x0 / level), shape[1] - s_shape[1])
        kept = None if known is None else _known_at(known, shape)
        stride = max(1, round(patch * stride_fraction))
        gy, gx = np.meshgrid(
            grid_positions(shape[0], patch, stride), grid_positions(shape[1], patch, stride), indexing="ij"
        )
        gy, gx = gy.ravel(), gx.ravel()
        if X is None:
            pick = rng.integers(0, len(feats.cand_y), len(gy))
            X, wsum = vote(S, feats.cand_y[pick], feats.cand_x[pick], gy, gx, np.ones(len(gy)), shape, patch)
        else:
            X = _resize(X, shape)
            wsum = np.ones(shape, np.float32)
        # the E- and M-steps only for patches that reach a texel that is not kept (the rest vote in vain),
        # and the robust weights normalized over them: patches inside the sample match themselves at
        # distance 0 and took over 99% of the weight, making lambda's meaning depend on the sample's share
        free = free_patches(_kept_mask(shape, S, sy, sx, kept), gy, gx, patch)
        gy, gx = gy[free], gx[free]
        control = _control(T, V, params.lambda_)
        _apply_control(X, wsum, control, n_free)
        _keep(X, S, sy, sx, kept)
        changes = []
        scale = np.abs(X).mean()
        for it in progress_bar(  # no free patch (an output the sample covers): nothing to synthesize
            range(iterations if len(gy) else 0),
            desc=f"TO at 1/{level} scale, {patch}x{patch}",
            enabled=progress,
            unit="it",
        ):
            idx, dist = nearest(feats.queries(X, gy, gx), feats.candidates)
            weights = (dist + 1e-6) ** ((params.robust_r - 2.0) / 2.0)
            weights /= weights.mean()
            X_new, wsum = vote(S, feats.cand_y[idx], feats.cand_x[idx], gy, gx, weights, shape, patch)
            if params.discrete_final and n_pass == len(scheduled) - 1 and it == iterations - 1:
                X_new = _select(
                    S, feats.cand_y[idx], feats.cand_x[idx], gy, gx, X_new, wsum, T, V, n_free, params.lambda_, patch
                )
            _apply_control(X_new, wsum, control, n_free)
            _keep(X_new, S, sy, sx, kept)
            step = np.subtract(X_new, X)
            np.abs(step, out=step)
            changes.append(float(step.mean() / max(scale, 1e-12)))
            X, scale = X_new, np.abs(X_new).mean()
        history.append(changes)
    return X, history
