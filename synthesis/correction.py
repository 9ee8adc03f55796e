"""Corrections of Texture Optimization's result learned on the held-out border (docs/method.md).

After Texture Optimization every texel's eigen-texture vector x (k,) leaves a residual against the
photographs, r = b - g(x) (m,: log photograph minus the constraint model's value, 0 where a row is not
valid). The correction is x + [r's 3 x 3 neighbourhood, 1] K: K (9 m + 1, k) is the ridge regression of
the error z_true - x on those features over the held-out border, where the truth is the measured sample.
It generalizes the constrained blend's linearized gain (one texel's residual, a prior and a noise model
assumed) to the gain the border shows, with the neighbours' residuals, which carry what a single texel's
few constraint rows cannot (measured in docs/benchmarks.md: the blend oracle). The ridge weight is
chosen by cross-fitting on the border's two halves, from a fixed grid, by the error in z.

The nearest-neighbour correction (`NeighbourCorrection`) is its nonparametric counterpart: x plus the mean
error z_true - x of the border texels nearest in standardized features [r's 3 x 3 neighbourhood, the
3 x 3 neighbourhood of x's LEADING leading components]. With x among the features it learns what a linear
map of the residual cannot: where Texture Optimization copied which kind of patch, and what the photographs
then say about it (measured on the top rows, docs/benchmarks.md: the blend oracle's `knn`). The number of
neighbours is chosen by cross-fitting on the border's halves, from a fixed grid, by the error in z. It
searches in the border's leading principal components of the standardized features (VARIANCE_KEPT of
their variance): the same neighbours' mean error for a fraction of the distances' cost (docs/benchmarks.md).

The two are combined, w linear + (1 - w) nearest-neighbour, with w from LINEAR_WEIGHTS chosen by their
cross-fitted predictions' error on the border (`synthesis.enlarge`): stacking (Wolpert 1992, Breiman 1996),
which pays where the two err differently (measured in docs/benchmarks.md).

Shapes: residual maps (H, W, m) float32; features of n texels (n, 9 m); K (9 m + 1, k) float64;
nearest-neighbour features (n, f = 9 (m + LEADING)) float32, their principal coordinates (n, d <= f) float32.
"""

from typing import NamedTuple

import numpy as np

from synthesis.nearest import k_nearest_numpy

__all__ = [
    "RADIUS",
    "RIDGE_GRID",
    "residual_map",
    "residual_of",
    "model_values",
    "neighbourhood_features",
    "ridge_solve",
    "correction_of",
    "corrected",
    "fit_correction",
    "LEADING",
    "NEIGHBOUR_GRID",
    "neighbour_features",
    "NeighbourCorrection",
    "fit_neighbour_correction",
    "feature_scales",
    "principal_basis",
    "feature_covariance",
    "VARIANCE_KEPT",
    "MAX_CANDIDATES",
    "LINEAR_WEIGHTS",
    "describe_correction",
]

#: The neighbourhood's radius: 3 x 3 texels (chosen on wood, leather and carpet: the 1 x 1 one gained less
#: on five of their six rows, the 5 x 5 one on four and as much on a fifth, docs/method.md).
RADIUS = 1
#: Ridge weights tried, relative to the mean diagonal of the features' Gram matrix.
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
#: x's leading components in the nearest-neighbour correction's features, and the numbers of nearest border
#: texels tried (chosen on the blend oracle's wood, leather and carpet top rows at dome1-13, docs/benchmarks.md).
LEADING = 8
NEIGHBOUR_GRID = (4, 8, 16, 32)
#: At most this many border texels are searched (every j-th in raster order beyond it): the search's cost per
#: output texel is then bounded whatever the sample's size (docs/benchmarks.md).
MAX_CANDIDATES = 8192
#: The nearest-neighbour search runs in the fewest leading principal components of the border's standardized
#: features that hold this fraction of their variance (chosen on wood, leather and carpet, docs/benchmarks.md).
VARIANCE_KEPT = 0.99
#: Weights w of the linear correction tried in the combination w linear + (1 - w) nearest-neighbour: 0 and 1
#: are either alone.
LINEAR_WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Texels per batch when gathering features (memory: batch x 9 m x 8 bytes).
BATCH = 4096


def residual_map(model, x, targets, valid, texels=None):
    """r (H, W, m) float32: log targets (H, W, m) minus the model's values of x (H, W, k), 0 where not
    `valid`; `texels` (H W,) flat indices for the per-texel operator, or None."""
    return residual_of(model_values(model, x, texels), targets, valid)


def residual_of(values, targets, valid):
    """r (H, W, m) float32: log targets minus the model's log `values` (both (H, W, m)), 0 where not `valid`."""
    return np.where(valid, targets - values, 0.0).astype(np.float32)


def model_values(model, x, texels=None):
    """(H, W, m) float64: the constraint model's log values of x (H, W, k), in batches of BATCH texels;
    `texels` as in `residual_map`."""
    H, W, k = x.shape
    out = np.empty((H, W, model.m))
    flat, rows = x.reshape(-1, k), out.reshape(-1, model.m)
    for s in range(0, H * W, BATCH):
        rows[s : s + BATCH] = model.evaluate(flat[s : s + BATCH], None if texels is None else texels[s : s + BATCH])
    return out


def neighbourhood_features(r, rows, cols, radius=RADIUS):
    """(n, (2 radius + 1)^2 m) float64: the residuals r (H, W, m) of the texels (rows, cols) (n,) and of
    their neighbours, offsets in raster order, mirrored at the edges (reflect-101, as np.pad 'reflect')."""
    H, W, m = r.shape
    side = 2 * radius + 1
    out = np.empty((len(rows), side * side * m))
    for i, (dy, dx) in enumerate((dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)):
        out[:, i * m : (i + 1) * m] = r[_mirror(rows + dy, H), _mirror(cols + dx, W)]
    return out


def _mirror(i, n):
    """Indices reflected into 0..n-1 without repeating the edge (reflect-101); n >= 2 for |offset| < n."""
    i = np.abs(i)
    return np.where(i >= n, 2 * (n - 1) - i, i) if n > 1 else np.zeros_like(i)


def ridge_solve(G, B, lam):
    """K (f + 1, k) minimizing |X K - Y|^2 + lam * mean(diag(F^T F)) * |K without its last row|^2, from
    G = X^T X (f + 1, f + 1) and B = X^T Y (f + 1, k) of X = [F, 1]: the offset is not shrunk. Features
    that are all 0 (no valid constraint row anywhere) get K 0: the weight is then relative to 1."""
    mean_square = np.trace(G[:-1, :-1]) / max(len(G) - 1, 1)
    reg = np.full(len(G), lam * (mean_square if mean_square > 0 else 1.0))
    reg[-1] = 0.0
    return np.linalg.solve(G + np.diag(reg), B)


def correction_of(F, K):
    """The correction [F, 1] K (n, k) of features F (n, f)."""
    return F @ K[:-1] + K[-1]


def corrected(x, r, K, rows, cols):
    """x (n, k) of the texels (rows, cols) plus their correction from the residual map r (H, W, m), in
    batches of BATCH texels."""
    out = np.array(x, np.float64)
    for s in range(0, len(out), BATCH):
        out[s : s + BATCH] += correction_of(neighbourhood_features(r, rows[s : s + BATCH], cols[s : s + BATCH]), K)
    return out


def fit_correction(r, rows, cols, Y, first, grid=RIDGE_GRID):
    """The correction learned on the border: its texels (rows, cols) (n,) with residual map r (H, W, m),
    their errors Y (n, k) = z_true - x, `first` (n,) bool its first half. Returns (K fitted on all n, its
    ridge weight, the cross-fitted corrections (n, k): each half's from K fitted on the other half); the
    weight from `grid` with the least cross-fitted squared error in z. Features in batches: memory
    O(BATCH f + f^2)."""
    halves = (np.asarray(first, bool), ~np.asarray(first, bool))
    f = (2 * RADIUS + 1) ** 2 * r.shape[-1] + 1
    G = [np.zeros((f, f)) for _ in halves]
    B = [np.zeros((f, Y.shape[1])) for _ in halves]
    yy = [0.0, 0.0]
    for s in range(0, len(rows), BATCH):
        F = neighbourhood_features(r, rows[s : s + BATCH], cols[s : s + BATCH])
        X = np.concatenate([F, np.ones((len(F), 1))], axis=1)
        for h, half in enumerate(halves):
            part, y = X[half[s : s + BATCH]], Y[s : s + BATCH][half[s : s + BATCH]]
            G[h] += part.T @ part
            B[h] += part.T @ y
            yy[h] += float((y * y).sum())

    def test_sse(K, h):  # |X K - Y|^2 over half h, from its Gram matrices
        return yy[h] - 2.0 * float((K * B[h]).sum()) + float((K * (G[h] @ K)).sum())

    best = None
    for lam in grid:
        Ks = [ridge_solve(G[1 - h], B[1 - h], lam) for h in range(2)]  # Ks[h]: fitted on the other half
        sse = test_sse(Ks[0], 0) + test_sse(Ks[1], 1)
        if best is None or sse < best[0]:
            best = (sse, lam, Ks)
    _, lam, Ks = best
    cross = np.empty(Y.shape)
    for s in range(0, len(rows), BATCH):
        F = neighbourhood_features(r, rows[s : s + BATCH], cols[s : s + BATCH])
        for h, half in enumerate(halves):
            sel = half[s : s + BATCH]
            cross[s : s + BATCH][sel] = correction_of(F[sel], Ks[h])
    return ridge_solve(G[0] + G[1], B[0] + B[1], lam), lam, cross


def neighbour_features(r, x, rows, cols):
    """(n, 9 (m + min(LEADING, k))) float32: the 3 x 3 neighbourhoods of the residuals r (H, W, m) and of
    the LEADING leading components of x (H, W, k) at the texels (rows, cols) (n,), as
    `neighbourhood_features`."""
    lead = x[..., :LEADING]
    return np.concatenate(
        [neighbourhood_features(r, rows, cols), neighbourhood_features(lead, rows, cols)], axis=1
    ).astype(np.float32)


class NeighbourCorrection(NamedTuple):
    """The border's texels in principal coordinates (`features` (M, d) float32: (F - centre) / scale, both
    (f,), times `basis` (f, d)), their errors z_true - x (M, k) float32 and the number of them averaged."""

    centre: np.ndarray
    scale: np.ndarray
    basis: np.ndarray
    features: np.ndarray
    errors: np.ndarray
    neighbours: int

    def coordinates(self, F):
        """Features F (n, f) in the border's principal coordinates (n, d) float32."""
        return ((F - self.centre) / self.scale).astype(np.float32) @ self.basis

    def __call__(self, F):
        """The correction (n, k) float64 of texels with features F (n, f): the mean error of their
        `neighbours` nearest border texels."""
        idx, _ = k_nearest_numpy(self.coordinates(F), self.features, self.neighbours)
        return self.errors[idx].mean(axis=1, dtype=np.float64)

    def corrected(self, x, r, xmap, rows, cols):
        """x (n, k) of the texels (rows, cols) plus their correction, from the residual map r (H, W, m) and
        the eigen-textures xmap (H, W, k), in batches of BATCH texels."""
        out = np.array(x, np.float64)
        for s in range(0, len(out), BATCH):
            out[s : s + BATCH] += self(neighbour_features(r, xmap, rows[s : s + BATCH], cols[s : s + BATCH]))
        return out


def fit_neighbour_correction(r, x, rows, cols, Y, first, grid=NEIGHBOUR_GRID, max_candidates=None, variance=None):
    """The nearest-neighbour correction learned on the border: its texels (rows, cols) (n,) with residual
    map r (H, W, m) and eigen-textures x (H, W, k), their errors Y (n, k) = z_true - x, `first` (n,) bool its
    first half. Returns (the `NeighbourCorrection` of the border's texels, its number of neighbours, the
    cross-fitted corrections (n, k): each half's from the other half's texels); the number from `grid` (at
    most the smaller half's size) with the least cross-fitted squared error in z. The texels searched, of
    all n or of a half, are `strided` to at most `max_candidates` (default MAX_CANDIDATES). Features
    standardized by `feature_scales` and searched in the `principal_basis` of all n texels' at `variance`
    (default VARIANCE_KEPT). Features in batches: memory O(n max(grid)) int32 indices beside Y."""
    cap = MAX_CANDIDATES if max_candidates is None else max_candidates
    centre, scale = feature_scales(r, x, rows, cols)

    def standardized(at):
        return ((neighbour_features(r, x, rows[at], cols[at]) - centre) / scale).astype(np.float32)

    basis = principal_basis(
        feature_covariance(standardized, len(rows)), VARIANCE_KEPT if variance is None else variance
    )

    def coordinates(at):
        return standardized(at) @ basis

    halves = [np.flatnonzero(first), np.flatnonzero(~np.asarray(first, bool))]
    if not all(len(h) for h in halves):
        raise ValueError("the border's two halves must both hold texels")
    fits = [strided(h, cap) for h in halves]
    smaller = min(len(f) for f in fits)
    grid = [g for g in grid if g <= smaller] or [smaller]
    nearest = np.empty((len(rows), max(grid)), np.int32)  # each texel's nearest of the other half, in order
    sse = dict.fromkeys(grid, 0.0)
    for test, fit in ((halves[0], fits[1]), (halves[1], fits[0])):
        candidates = coordinates(fit)
        for s in range(0, len(test), BATCH):
            part = test[s : s + BATCH]
            idx, _ = k_nearest_numpy(coordinates(part), candidates, max(grid))
            nearest[part] = fit[idx]
            ahead = np.cumsum(Y[fit[idx]], axis=1)  # ahead[:, j]: the sum over the j + 1 nearest
            for g in grid:
                sse[g] += float(((ahead[:, g - 1] / g - Y[part]) ** 2).sum())
    best = min(grid, key=sse.get)
    cross = np.empty(Y.shape)
    for s in range(0, len(rows), BATCH):
        cross[s : s + BATCH] = np.cumsum(Y[nearest[s : s + BATCH, :best]], axis=1)[:, -1] / best
    keep = strided(np.arange(len(rows)), cap)
    model = NeighbourCorrection(centre, scale, basis, coordinates(keep), Y[keep].astype(np.float32), best)
    return model, best, cross


def feature_scales(r, x, rows, cols):
    """(centre, scale) (f,) float32 of the nearest-neighbour features of the border's texels (rows, cols):
    each column's mean and standard deviation over them, in float64, in batches; a residual column's over
    the texels where it is not 0 only (0: its photograph row is not valid there), so that a photograph
    valid at few border texels is not magnified where it is valid outside. A column without spread (or
    without a valid texel) gets scale 1."""
    m = r.shape[-1]
    residual = np.arange(9 * (m + min(LEADING, x.shape[-1]))) < 9 * m

    def batches():  # (features float64, which of them count) per batch of texels
        for s in range(0, len(rows), BATCH):
            F = neighbour_features(r, x, rows[s : s + BATCH], cols[s : s + BATCH]).astype(np.float64)
            yield F, (F != 0) | ~residual

    count, total = np.zeros(len(residual)), np.zeros(len(residual))
    for F, use in batches():
        count += use.sum(axis=0)
        total += np.where(use, F, 0.0).sum(axis=0)
    centre = total / np.maximum(count, 1)
    square = np.zeros(len(residual))
    for F, use in batches():
        square += np.where(use, (F - centre) ** 2, 0.0).sum(axis=0)
    spread = np.sqrt(square / np.maximum(count, 1))
    return centre.astype(np.float32), np.where(spread > 0, spread, 1.0).astype(np.float32)


def principal_basis(covariance, variance):
    """(f, d) float32: the leading eigenvectors of a `covariance` (f, f), the fewest d whose eigenvalues hold
    at least the fraction `variance` (0 < variance <= 1) of their sum; at least one. Distances in
    coordinates (F - centre) @ basis are those of F less the variance left out."""
    if not 0 < variance <= 1:
        raise ValueError(f"the variance kept must be in (0, 1], not {variance}")
    values, vectors = np.linalg.eigh(np.asarray(covariance, np.float64))
    held = np.cumsum(np.maximum(values[::-1], 0.0))
    d = 1 + int(np.searchsorted(held, variance * held[-1] * (1 - 1e-12)))
    return np.ascontiguousarray(vectors[:, ::-1][:, : min(d, len(values))], np.float32)


def feature_covariance(standardized, n):
    """(f, f) float64: the covariance of the features `standardized(at)` (len(at), f) of the texels 0..n-1,
    from batches of BATCH."""
    total, gram = 0.0, 0.0
    for s in range(0, n, BATCH):
        S = standardized(np.arange(s, min(s + BATCH, n))).astype(np.float64)
        total, gram = total + S.sum(axis=0), gram + S.T @ S
    mean = total / n
    return gram / n - np.outer(mean, mean)


def strided(indices, cap):
    """`indices` (n,), every ceil(n / cap)-th from the first: at most `cap` of them, spread over all."""
    return indices[:: -(-len(indices) // cap)] if len(indices) > cap else indices


def describe_correction(record):
    """'linear correction', 'nearest-neighbour correction (the mean error of the g most similar border
    texels)' or 'combined correction (w linear, 1 - w nearest-neighbour: the mean error of the g most similar
    border texels)' for a correction's record in an enlarged BTF's provenance (docs/formats.md); records
    written before the nearest-neighbour correction existed have no "kind" and were linear. "Similar" in the
    features, not near on the texel grid (a 3 x 3 neighbourhood of a texel is the features' `radius` 1)."""
    kind = record.get("kind", "linear")
    if kind == "linear":
        return "linear correction"
    nearest = f"the mean error of the {record['neighbours']} most similar border texels"
    if kind == "neighbours":
        return f"nearest-neighbour correction ({nearest})"
    w = record["linear_weight"]
    return f"combined correction ({w:g} linear, {1 - w:g} nearest-neighbour: {nearest})"
