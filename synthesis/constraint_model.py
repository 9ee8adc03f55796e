"""How the sample's BTF predicts each constraint from a texel's eigen-texture vector z (k,).

A direction constraint (view v, light l) is linear in log space: log(C + eps)
~ U_c z, with U_c (3, k) the rows of U for (v, l), interpolated over the
sample's view and light samplings when (v, l) is not sampled. A mean
constraint (Eq. 10) is the mean over lights in linear radiance,
C + eps = (1 / n_l) sum_l exp(U_vl z): nonlinear in z; its log is a
log-sum-exp whose Jacobian is the softmax-weighted mean of the rows U_vl.
Rows are stacked three per constraint (R, G, B) in the set's order: m = 3 n_c.
"""

import numpy as np

from acquisition.dome import Sampling, to_theta_phi
from acquisition.errors import InputError

__all__ = ["ConstraintModel"]

#: A constraint direction this close to a sampled one (degrees) counts as covered even outside the hull.
COVER_TOLERANCE_DEG = 0.5


class ConstraintModel:
    """Log constraint values and their Jacobian as functions of z, for one sample BTF and constraint set."""

    def __init__(self, U, view_dirs, light_dirs, eps, cset):
        self.eps = float(eps)
        views = Sampling.from_directions("sample views", view_dirs)
        lights = Sampling.from_directions("sample lights", light_dirs)
        U = np.asarray(U, np.float64)
        self.k = U.shape[3]
        self.linear_rows = []   # (row offset, (3, k)) for direction constraints
        self.mean_rows = []     # (row offset, (n_lights, 3, k)) for mean constraints
        missing = []
        for i, c in enumerate(cset.constraints):
            if not views.covers(c.view, COVER_TOLERANCE_DEG):
                missing.append(f"constraint {i} ({c.describe()}): its view")
            if c.light is not None and not lights.covers(c.light, COVER_TOLERANCE_DEG):
                missing.append(f"constraint {i} ({c.describe()}): its light")
            vi, vw = views.interpolation_weights(c.view)
            rows_v = np.tensordot(vw, U[vi], axes=1)  # (n_lights, 3, k)
            if c.kind == "direction":
                li, lw = lights.interpolation_weights(c.light)
                self.linear_rows.append((3 * i, np.tensordot(lw, rows_v[li], axes=1)))
            else:
                self.mean_rows.append((3 * i, rows_v))
        if missing:
            theta = to_theta_phi(views.directions)[0].max(), to_theta_phi(lights.directions)[0].max()
            raise InputError(f"the sample's sampling (views up to {theta[0]:.1f}, lights up to {theta[1]:.1f} "
                             f"degrees) does not cover {'; '.join(missing)}")
        self.m = 3 * len(cset.constraints)
        self.is_linear = not self.mean_rows
        self._A = np.zeros((self.m, self.k))
        for r, rows in self.linear_rows:
            self._A[r:r + 3] = rows

    @property
    def condition(self):
        """Ratio of the largest to the smallest singular value of the linear rows (1 if there are none)."""
        rows = np.vstack([r for _, r in self.linear_rows]) if self.linear_rows else None
        if rows is None:
            return 1.0
        sv = np.linalg.svd(rows, compute_uv=False)
        return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")

    @property
    def A(self):
        """(m, k) matrix of the linear rows (zeros where a mean constraint's rows are)."""
        return self._A

    def evaluate(self, z):
        """Log constraint values (N, m) for eigen-texture vectors z (N, k)."""
        z = np.asarray(z, np.float64)
        out = z @ self._A.T
        for r, rows in self.mean_rows:
            e = np.einsum("lck,nk->nlc", rows, z)
            top = e.max(axis=1, keepdims=True)
            out[:, r:r + 3] = (top[:, 0] + np.log(np.exp(e - top).mean(axis=1)))
        return out

    def jacobian(self, z):
        """d evaluate / dz: (N, m, k)."""
        z = np.asarray(z, np.float64)
        jac = np.broadcast_to(self._A, (len(z),) + self._A.shape).copy()
        for r, rows in self.mean_rows:
            e = np.einsum("lck,nk->nlc", rows, z)
            w = np.exp(e - e.max(axis=1, keepdims=True))
            w /= w.sum(axis=1, keepdims=True)
            jac[:, r:r + 3] = np.einsum("nlc,lck->nck", w, rows)
        return jac

    def targets(self, cset):
        """Log target values (H, W, m) float32 and validity (H, W, m) bool from the constraint images."""
        h, w = cset.size
        values = np.empty((h, w, self.m), np.float32)
        valid = np.ones((h, w, self.m), bool)
        for i, c in enumerate(cset.constraints):
            values[..., 3 * i:3 * i + 3] = np.log(np.maximum(c.image, 0.0) + np.float32(self.eps))
            if c.mask is not None:
                valid[..., 3 * i:3 * i + 3] = c.mask[..., None]
        return values, valid
