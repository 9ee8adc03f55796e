"""The constrained blend of Eqs. 4-6: per texel, the point between two results that meets the constraints.

Per texel minimize alpha |x - b1|^2 + beta |x - b2|^2 subject to g(x) = b.
The objective equals (alpha + beta) |x - x0|^2 + const with
x0 = (alpha b1 + beta b2) / (alpha + beta), so the answer is the point of
the constraint set nearest to x0. For linear constraints A x = b it is
x = x0 - A^T (A A^T)^+ (A x0 - b), one matrix for all texels. Mean-colour
constraints are nonlinear (a log-sum-exp of z): they are linearized at the
current x and the minimum-norm step is repeated (Gauss-Newton) until the
residual is below `tolerance`. Texels where a constraint is not valid keep
that row's residual at zero.

With the exact per-texel operator (`ConstraintModel.per_texel`) A varies per
texel: the same closed forms are solved per texel, batched, with the rows
of a batch built on demand (`ConstraintModel.rows`), so memory is bounded by
`MAX_ROW_ELEMENTS` float64 per batch whatever the image size.
"""

import numpy as np

__all__ = ["constrained_blend", "GAUSS_NEWTON_ITERATIONS", "RESIDUAL_TOLERANCE", "MAX_ROW_ELEMENTS"]

GAUSS_NEWTON_ITERATIONS = 20
#: Gauss-Newton stops when every |residual| (exact constraints) or every step (soft ones) is below this.
RESIDUAL_TOLERANCE = 1e-7
#: Texels per batch: bounds the memory of the solve (the (N, m, k) Jacobian of mean constraints).
BATCH = 8192
#: Per-texel operators: at most this many float64 elements of (batch, m, k) rows at once (32 MiB).
MAX_ROW_ELEMENTS = 2**22
#: Relative Tikhonov term that keeps per-texel J J^T invertible.
_RIDGE = 1e-12


def _masked_residual(model, x, b, valid, texels=None):
    r = model.evaluate(x, texels) - b
    if valid is not None:
        r[~valid] = 0.0
    return r


def constrained_blend(b1, b2, model, b, alpha=1.0, beta=1.0, valid=None, rcond=0.0, noise=0.0, prior=None, texels=None):
    """Blend (N, k) results b1, b2 so that model.evaluate(x) = b (N, m) where `valid` (N, m).

    Default: the exact constraint, x nearest to x0 in the Euclidean norm.
    `rcond` > 0 truncates the pseudo-inverse (directions of A whose
    eigenvalue of A A^T is below rcond times the largest stay unconstrained).
    `noise` > 0 makes the constraint soft, as for targets with that standard
    deviation (log radiance; a scalar or one per row, (m,)), and `prior`
    measures the distance to x0 in those variances ((k,) per component) or
    that covariance ((k, k), the error covariance of x0): the MAP estimate
    x = x0 + P J^T (J P J^T + noise^2 I)^-1 (b - g(x) + J (x - x0)), iterated
    (Gauss-Newton) for mean constraints, one step for linear ones.
    `texels` (N,): flat indices of the rows' texels into the constraint set's
    grid, for a per-texel model (default: the rows are the grid's texels in order).
    Returns x (N, k) float64 and the largest final |residual|.
    """
    b1, b2, b = np.asarray(b1), np.asarray(b2), np.asarray(b)
    prior = np.ones(model.k) if prior is None else np.asarray(prior, np.float64)
    noise2 = np.broadcast_to(np.asarray(noise, np.float64) ** 2, (model.m,))
    texels = _texels(model, len(b1), texels)
    x = np.empty(b1.shape, np.float64)
    gain = None
    if model.is_linear and not model.per_texel:
        gain = _gain(model.A, prior, noise2, rcond)
    batch = BATCH if texels is None else max(1, min(BATCH, MAX_ROW_ELEMENTS // (model.m * model.k)))
    worst = 0.0
    for start in range(0, len(x), batch):
        sl = slice(start, start + batch)
        vb = None if valid is None else valid[sl]
        tb = None if texels is None else texels[sl]
        x0 = (alpha * b1[sl].astype(np.float64) + beta * b2[sl].astype(np.float64)) / (alpha + beta)
        bb = b[sl].astype(np.float64)
        if gain is not None:
            x[sl] = x0 - _masked_residual(model, x0, bb, vb) @ gain.T
            r = _masked_residual(model, x[sl], bb, vb)
        elif model.is_linear:
            rows = model.rows(tb)  # built once per batch: the residuals below use them directly
            x[sl] = x0 - _gain_times(rows, prior, noise2, rcond, _rows_residual(rows, x0, bb, vb))
            r = _rows_residual(rows, x[sl], bb, vb)
        else:
            x[sl] = _gauss_newton(model, x0, bb, vb, noise2, prior, tb)
            r = _masked_residual(model, x[sl], bb, vb, tb)
        worst = max(worst, float(np.abs(r).max(initial=0.0)))
    return x, worst


def _rows_residual(rows, x, b, valid):
    """Per-texel linear residual rows x - b (N, m), zero where not `valid`."""
    r = np.einsum("nmk,nk->nm", rows, x) - b
    if valid is not None:
        r[~valid] = 0.0
    return r


def _texels(model, n, texels):
    """The texel indices (N,) a per-texel model needs (None for a nominal one), checked against the grid."""
    if not model.per_texel:
        return None
    count = model.size[0] * model.size[1]
    if texels is None:
        if n != count:
            raise ValueError(f"{n} rows for a per-texel model of {count} texels: pass their texel indices")
        return np.arange(n)
    texels = np.asarray(texels)
    if texels.shape != (n,) or texels.min(initial=0) < 0 or texels.max(initial=0) >= count:
        raise ValueError(f"texel indices must be ({n},) in 0..{count - 1}")
    return texels


def _times_prior(A, prior):
    """A P for rows A (..., m, k) and P the diagonal (k,) or the matrix (k, k) of `prior`."""
    return A * prior if prior.ndim == 1 else A @ prior


def _system(A, prior, noise2):
    """(A P, A P A^T + diag(noise2)) for rows A (m, k) or per texel (N, m, k)."""
    AP = _times_prior(A, prior)
    return AP, AP @ np.swapaxes(A, -1, -2) + np.diag(noise2)


def _solve(M, B, noise2, rcond):
    """M^+ B for the symmetric M (..., m, m) of `_system` and B (..., m, j).

    With every noise2 > 0 and no truncation M is positive definite and is solved (LU): the same as the
    pseudo-inverse (tests/synthesis/test_blend_and_search.py) at a fraction of its time, and without the
    batched eigendecomposition that OpenBLAS's threads slow twentyfold on small matrices.
    """
    if rcond == 0 and np.all(noise2 > 0):
        return np.linalg.solve(M, B)
    return np.linalg.pinv(M, rcond=max(rcond, 1e-15), hermitian=True) @ B


def _gain(A, prior, noise2, rcond):
    """P A^T (A P A^T + diag(noise2))^+ for A (m, k) or per texel (N, m, k): (k, m) or (N, k, m)."""
    AP, M = _system(A, prior, noise2)
    return np.swapaxes(_solve(M, AP, noise2, rcond), -1, -2)


def _gain_times(A, prior, noise2, rcond, r):
    """`_gain` (N, k, m) of per-texel rows A (N, m, k) applied to r (N, m): (N, k), one right-hand side
    per texel instead of k."""
    AP, M = _system(A, prior, noise2)
    return np.einsum("nmk,nm->nk", AP, _solve(M, r[..., None], noise2, rcond)[..., 0])


def _gauss_newton(model, x0, b, valid, noise2, prior, texels=None):
    """Nonlinear constraints by Gauss-Newton, in the metric of `prior`.

    `noise2` (m,): the rows' noise variances. With noise 0: minimum-norm steps from the current x onto the linearized
    constraint until the residual vanishes (this converges where the plain
    Gauss-Newton step for the nearest point can oscillate). With noise > 0:
    the Gauss-Newton iteration of the MAP estimate around x0.
    """
    soft = bool(np.any(noise2 > 0))
    x = x0.copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        J = model.jacobian(x, texels)
        r = -_masked_residual(model, x, b, valid, texels)
        if soft:
            r += np.einsum("nmk,nk->nm", J, x - x0)
        elif np.abs(r).max() < RESIDUAL_TOLERANCE:
            break
        if valid is not None:
            J[~valid] = 0.0
            r[~valid] = 0.0
        JP = _times_prior(J, prior)
        M = JP @ J.transpose(0, 2, 1)
        diag = np.arange(model.m)
        M[:, diag, diag] += noise2 + _RIDGE * np.trace(M, axis1=1, axis2=2)[:, None] + 1e-30
        step = (JP.transpose(0, 2, 1) @ np.linalg.solve(M, r[..., None]))[..., 0]
        new = x0 + step if soft else x + step
        moved = np.abs(new - x).max()
        x = new
        if soft and moved < RESIDUAL_TOLERANCE:
            break
    return x
