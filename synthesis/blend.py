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

GAUSS_NEWTON_ITERATIONS = 20
#: Gauss-Newton stops when every |residual| (exact constraints) or every step (soft ones) is below this.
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


def constrained_blend(b1, b2, model, b, alpha=1.0, beta=1.0, valid=None, rcond=0.0, noise=0.0, prior=None):
    """Blend (N, k) results b1, b2 so that model.evaluate(x) = b (N, m) where `valid` (N, m).

    Default: the exact constraint, x nearest to x0 in the Euclidean norm.
    `rcond` > 0 truncates the pseudo-inverse (directions of A whose
    eigenvalue of A A^T is below rcond times the largest stay unconstrained).
    `noise` > 0 makes the constraint soft, as for targets with that standard
    deviation (log radiance), and `prior` (k,) measures the distance to x0
    in those per-component variances: the MAP estimate
    x = x0 + P J^T (J P J^T + noise^2 I)^-1 (b - g(x) + J (x - x0)), iterated
    (Gauss-Newton) for mean constraints, one step for linear ones.
    Returns x (N, k) float64 and the largest final |residual|.
    """
    b1, b2, b = np.asarray(b1), np.asarray(b2), np.asarray(b)
    prior = np.ones(model.k) if prior is None else np.asarray(prior, np.float64)
    x = np.empty(b1.shape, np.float64)
    gain = None
    if model.is_linear:
        A = model.A
        gain = (prior[:, None] * A.T) @ np.linalg.pinv((A * prior) @ A.T + noise**2 * np.eye(model.m),
                                                       rcond=max(rcond, 1e-15), hermitian=True)
    worst = 0.0
    for start in range(0, len(x), BATCH):
        sl = slice(start, start + BATCH)
        vb = None if valid is None else valid[sl]
        x0 = (alpha * b1[sl].astype(np.float64) + beta * b2[sl].astype(np.float64)) / (alpha + beta)
        bb = b[sl].astype(np.float64)
        if gain is not None:
            x[sl] = x0 - _masked_residual(model, x0, bb, vb) @ gain.T
        else:
            x[sl] = _gauss_newton(model, x0, bb, vb, noise, prior)
        worst = max(worst, float(np.abs(_masked_residual(model, x[sl], bb, vb)).max()))
    return x, worst


def _gauss_newton(model, x0, b, valid, noise, prior):
    """Nonlinear constraints by Gauss-Newton, in the metric of `prior`.

    With noise 0: minimum-norm steps from the current x onto the linearized
    constraint until the residual vanishes (this converges where the plain
    Gauss-Newton step for the nearest point can oscillate). With noise > 0:
    the Gauss-Newton iteration of the MAP estimate around x0.
    """
    x = x0.copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        J = model.jacobian(x)
        r = -_masked_residual(model, x, b, valid)
        if noise > 0:
            r += np.einsum("nmk,nk->nm", J, x - x0)
        elif np.abs(r).max() < RESIDUAL_TOLERANCE:
            break
        if valid is not None:
            J[~valid] = 0.0
            r[~valid] = 0.0
        JP = J * prior
        M = JP @ J.transpose(0, 2, 1)
        diag = np.arange(model.m)
        M[:, diag, diag] += noise**2 + _RIDGE * np.trace(M, axis1=1, axis2=2)[:, None] + 1e-30
        step = (JP.transpose(0, 2, 1) @ np.linalg.solve(M, r[..., None]))[..., 0]
        new = x0 + step if noise > 0 else x + step
        moved = np.abs(new - x).max()
        x = new
        if noise > 0 and moved < RESIDUAL_TOLERANCE:
            break
    return x
