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
"""

import numpy as np

__all__ = ["constrained_blend", "GAUSS_NEWTON_ITERATIONS", "RESIDUAL_TOLERANCE"]

GAUSS_NEWTON_ITERATIONS = 10
#: Stop the Gauss-Newton iteration when every |residual| (log radiance) is below this.
RESIDUAL_TOLERANCE = 1e-7
#: Texels per batch: bounds the memory of the solve (the (N, m, k) Jacobian of mean constraints).
BATCH = 8192
#: Relative Tikhonov term that keeps per-texel J J^T invertible.
_RIDGE = 1e-12


def _masked_residual(model, x, b, valid):
    r = model.evaluate(x) - b
    if valid is not None:
        r[~valid] = 0.0
    return r


def constrained_blend(b1, b2, model, b, alpha=1.0, beta=1.0, valid=None, rcond=0.0):
    """Blend (N, k) results b1, b2 so that model.evaluate(x) = b (N, m) where `valid` (N, m).

    `rcond` > 0 truncates the pseudo-inverse of A A^T (linear constraints):
    directions of A with singular value below sqrt(rcond) times the largest
    are left unconstrained instead of amplifying noise in the targets.
    Returns x (N, k) float64 and the largest final |residual|.
    """
    b1, b2, b = np.asarray(b1), np.asarray(b2), np.asarray(b)
    x = np.empty(b1.shape, np.float64)
    P = None
    if model.is_linear:
        A = model.A
        P = np.linalg.pinv(A @ A.T, rcond=max(rcond, 1e-15), hermitian=True) @ A
    worst = 0.0
    for start in range(0, len(x), BATCH):
        sl = slice(start, start + BATCH)
        vb = None if valid is None else valid[sl]
        x0 = (alpha * b1[sl].astype(np.float64) + beta * b2[sl].astype(np.float64)) / (alpha + beta)
        bb = b[sl].astype(np.float64)
        x[sl] = _project_linear(model, x0, bb, vb, P) if P is not None else _project_gauss_newton(model, x0, bb, vb)
        worst = max(worst, float(np.abs(_masked_residual(model, x[sl], bb, vb)).max()))
    return x, worst


def _project_linear(model, x0, b, valid, P):
    """x0 - A^T (A A^T)^+ (A x0 - b), with P = (A A^T)^+ A precomputed."""
    return x0 - _masked_residual(model, x0, b, valid) @ P


def _project_gauss_newton(model, x, b, valid):
    """Repeated minimum-norm steps x - J^T (J J^T)^-1 r(x) until every |r| < RESIDUAL_TOLERANCE."""
    x = x.copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        r = _masked_residual(model, x, b, valid)
        if np.abs(r).max() < RESIDUAL_TOLERANCE:
            break
        J = model.jacobian(x)
        if valid is not None:
            J[~valid] = 0.0
        JJ = J @ J.transpose(0, 2, 1)
        diag = np.arange(model.m)
        JJ[:, diag, diag] += _RIDGE * np.trace(JJ, axis1=1, axis2=2)[:, None] + 1e-30
        x -= (J.transpose(0, 2, 1) @ np.linalg.solve(JJ, r[..., None]))[..., 0]
    return x
