"""A linear correction of Texture Optimization's result learned on the held-out border (docs/method.md).

After Texture Optimization every texel's eigen-texture vector x (k,) leaves a residual against the
photographs, r = b - g(x) (m,: log photograph minus the constraint model's value, 0 where a row is not
valid). The correction is x + [r's 3 x 3 neighbourhood, 1] K: K (9 m + 1, k) is the ridge regression of
the error z_true - x on those features over the held-out border, where the truth is the measured sample.
It generalizes the constrained blend's linearized gain (one texel's residual, a prior and a noise model
assumed) to the gain the border shows, with the neighbours' residuals, which carry what a single texel's
few constraint rows cannot (measured in docs/benchmarks.md: the blend oracle). The ridge weight is
chosen by cross-fitting on the border's two halves, from a fixed grid, by the error in z.

Shapes: residual maps (H, W, m) float32; features of n texels (n, 9 m); K (9 m + 1, k) float64.
"""

import numpy as np

__all__ = [
    "RADIUS",
    "RIDGE_GRID",
    "residual_map",
    "neighbourhood_features",
    "ridge_solve",
    "correction_of",
    "corrected",
    "fit_correction",
]

#: The neighbourhood's radius: 3 x 3 texels (chosen on wood, leather and carpet: the 1 x 1 one gained less
#: on five of their six rows, the 5 x 5 one on four and as much on a fifth, docs/method.md).
RADIUS = 1
#: Ridge weights tried, relative to the mean diagonal of the features' Gram matrix.
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
#: Texels per batch when gathering features (memory: batch x 9 m x 8 bytes).
BATCH = 4096


def residual_map(model, x, targets, valid, texels=None):
    """r (H, W, m) float32: log targets (H, W, m) minus the model's values of x (H, W, k), 0 where not
    `valid`; `texels` (H W,) flat indices for the per-texel operator, or None."""
    H, W, k = x.shape
    r = np.empty((H, W, model.m), np.float32)
    flat = x.reshape(-1, k)
    out = r.reshape(-1, model.m)
    for s in range(0, H * W, BATCH):
        part = None if texels is None else texels[s : s + BATCH]
        out[s : s + BATCH] = targets.reshape(-1, model.m)[s : s + BATCH] - model.evaluate(flat[s : s + BATCH], part)
    return np.where(valid, r, np.float32(0.0))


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
