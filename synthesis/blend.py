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
#: Texels per batch of the nonlinear solve (bounds the (N, m, k) Jacobian).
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
    x0 = (alpha * np.asarray(b1, np.float64) + beta * np.asarray(b2, np.float64)) / (alpha + beta)
    b = np.asarray(b, np.float64)
    if model.is_linear:
        A = model.A
        P = np.linalg.pinv(A @ A.T, rcond=max(rcond, 1e-15), hermitian=True)
        r = _masked_residual(model, x0, b, valid)
        x = x0 - (r @ P.T) @ A
        return x, float(np.abs(_masked_residual(model, x, b, valid)).max())
    x = x0.copy()
    worst = 0.0
    for start in range(0, len(x), BATCH):
        sl = slice(start, start + BATCH)
        vb = None if valid is None else valid[sl]
        for _ in range(GAUSS_NEWTON_ITERATIONS):
            r = _masked_residual(model, x[sl], b[sl], vb)
            if np.abs(r).max() < RESIDUAL_TOLERANCE:
                break
            J = model.jacobian(x[sl])
            if vb is not None:
                J[~vb] = 0.0
            JJ = J @ J.transpose(0, 2, 1)
            diag = np.arange(model.m)
            JJ[:, diag, diag] += _RIDGE * np.trace(JJ, axis1=1, axis2=2)[:, None] + 1e-30
            y = np.linalg.solve(JJ, r[..., None])
            x[sl] -= (J.transpose(0, 2, 1) @ y)[..., 0]
        worst = max(worst, float(np.abs(_masked_residual(model, x[sl], b[sl], vb)).max()))
    return x, worst
