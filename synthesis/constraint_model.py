"""How the sample's BTF predicts each constraint from a texel's eigen-texture vector z (k,).

A direction constraint (view v, light l) is linear in log space: log(C + eps)
~ U_c z, with U_c (3, k) the rows of U for (v, l), interpolated over the
sample's view and light samplings when (v, l) is not sampled. A mean
constraint (Eq. 10) is the mean over lights in linear radiance,
C + eps = (1 / n_l) sum_l exp(U_vl z): nonlinear in z; its log is a
log-sum-exp whose Jacobian is the softmax-weighted mean of the rows U_vl.
Rows are stacked three per constraint (R, G, B) in the set's order: m = 3 n_c.

The exact per-texel operator: a set written by `btfdome rectify --correction
exact` holds the photographs uncorrected, with the directions v(p), l(p) at
which each texel p was really seen. Its direction constraints then have rows
per texel, U interpolated at (v(p), l(p)) with the samplings' weights (3 x 3
per texel): log C(p) ~ A_p z_p. The model keeps only the weights (72 bytes
per texel and such constraint) and builds the rows of a batch of texels on
demand (`rows`), so no (H W, m, k) array is ever formed. Texture
Optimization still compares nominal constraint channels, so the model also
gives the photographs corrected to first order (`first_order_targets`).
"""

import numpy as np
import scipy.sparse

from btfcore.directions import Sampling, to_theta_phi
from btfcore.errors import InputError

__all__ = ["ConstraintModel", "OPERATORS", "EXACT_CORRECTION"]

#: A constraint direction this close to a sampled one (degrees) counts as covered even outside the hull.
COVER_TOLERANCE_DEG = 0.5
#: "nominal": one set of rows per constraint at its nominal directions; "exact": rows per texel at its
#: actual directions (for sets of uncorrected photographs).
OPERATORS = ("nominal", "exact")
#: The set provenance's "correction" that marks the photographs as uncorrected, their direction maps the operator.
EXACT_CORRECTION = "exact"
#: Guard of the first-order ratio against a mean ABRDF of zero (linear radiance).
_MEAN_FLOOR = 1e-12


class ConstraintModel:
    """Log constraint values and their Jacobian as functions of z, for one sample BTF and constraint set."""

    def __init__(self, U, view_dirs, light_dirs, eps, cset, operator=None):
        """`operator`: one of `OPERATORS`, or None for the set's own (exact iff its provenance says
        correction "exact")."""
        self.eps = float(eps)
        views = Sampling.from_directions("sample views", view_dirs)
        lights = Sampling.from_directions("sample lights", light_dirs)
        U = np.asarray(U, np.float64)
        self._U, self._views, self._lights = U, views, lights
        self.k = U.shape[3]
        self.size = tuple(cset.size)
        self.operator = _operator(cset, operator)
        self.linear_rows = []  # (row offset, (3, k)) for direction constraints
        self.mean_rows = []  # (row offset, (n_lights, 3, k)) for mean constraints
        self.texel_rows = []  # (row offset, constraint index, (vi, vw, li, lw) each (H W, 3)) for exact ones
        missing = []
        for i, c in enumerate(cset.constraints):
            uncovered = [
                what
                for what, direction, sampling in (("view", c.view, views), ("light", c.light, lights))
                if direction is not None and not sampling.covers(direction, COVER_TOLERANCE_DEG)
            ]
            if uncovered:  # one entry per constraint, naming its view, its light or both
                missing.append(f"constraint {i} ({c.describe()}): its {' and '.join(uncovered)}")
            vi, vw = views.interpolation_weights(c.view)
            rows_v = np.tensordot(vw, U[vi], axes=1)  # (n_lights, 3, k)
            if c.kind == "direction":
                li, lw = lights.interpolation_weights(c.light)
                self.linear_rows.append((3 * i, np.tensordot(lw, rows_v[li], axes=1)))
                if self.operator == "exact":
                    self.texel_rows.append((3 * i, i, _texel_weights(views, lights, c, i)))
            else:
                self.mean_rows.append((3 * i, rows_v))
        if missing:
            theta = to_theta_phi(views.directions)[0].max(), to_theta_phi(lights.directions)[0].max()
            raise InputError(
                f"the sample's sampling (views up to {theta[0]:.1f}, lights up to {theta[1]:.1f} "
                f"degrees) does not cover {'; '.join(missing)}"
            )
        self.m = 3 * len(cset.constraints)
        self.is_linear = not self.mean_rows
        self.per_texel = bool(self.texel_rows)
        self._A = np.zeros((self.m, self.k))
        for r, rows in self.linear_rows:
            self._A[r : r + 3] = rows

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
        """(m, k) matrix of the linear rows at the nominal directions (zeros where a mean constraint's rows are)."""
        return self._A

    def rows(self, texels):
        """(N, m, k) float64 linear rows of the texels with flat indices `texels` (N,) into the set's grid.

        The nominal A for every texel, with the exact constraints' rows replaced by U interpolated at the
        texel's actual directions. Memory N m k * 8 bytes: callers pass batches.
        """
        texels = np.asarray(texels)
        n = len(texels)
        out = np.broadcast_to(self._A, (n,) + self._A.shape).copy()
        n_views, n_lights = self._U.shape[:2]
        pairs_U = self._U.reshape(n_views * n_lights, -1)  # (pairs, 3 k)
        for r, _, (vi, vw, li, lw) in self.texel_rows:
            # the 9 (view, light) vertex pairs of each texel and their weights, one sparse row per texel
            pairs = vi[texels][:, :, None] * n_lights + li[texels][:, None, :]
            weights = vw[texels][:, :, None] * lw[texels][:, None, :]
            S = scipy.sparse.csr_matrix(
                (weights.ravel(), pairs.ravel(), np.arange(0, 9 * n + 1, 9)), shape=(n, len(pairs_U))
            )
            out[:, r : r + 3] = (S @ pairs_U).reshape(n, 3, self.k)
        return out

    def _linear(self, z, texels):
        if texels is None or not self.per_texel:
            return z @ self._A.T
        return np.einsum("nmk,nk->nm", self.rows(texels), z)

    def evaluate(self, z, texels=None):
        """Log constraint values (N, m) for eigen-texture vectors z (N, k).

        `texels` (N,): flat indices of the texels into the set's grid, for the exact operator; None
        evaluates every constraint at its nominal directions (as for the sample's own constraint channels).
        """
        z = np.asarray(z, np.float64)
        out = self._linear(z, texels)
        for r, rows in self.mean_rows:
            e = np.einsum("lck,nk->nlc", rows, z)
            top = e.max(axis=1, keepdims=True)
            out[:, r : r + 3] = top[:, 0] + np.log(np.exp(e - top).mean(axis=1))
        return out

    def jacobian(self, z, texels=None):
        """d evaluate / dz: (N, m, k); `texels` as for `evaluate`."""
        z = np.asarray(z, np.float64)
        if texels is None or not self.per_texel:
            jac = np.broadcast_to(self._A, (len(z),) + self._A.shape).copy()
        else:
            jac = self.rows(texels)
        for r, rows in self.mean_rows:
            e = np.einsum("lck,nk->nlc", rows, z)
            w = np.exp(e - e.max(axis=1, keepdims=True))
            w /= w.sum(axis=1, keepdims=True)
            jac[:, r : r + 3] = np.einsum("nlc,lck->nck", w, rows)
        return jac

    def targets(self, cset):
        """Log target values (H, W, m) float32 and validity (H, W, m) bool from the constraint images."""
        h, w = cset.size
        values = np.empty((h, w, self.m), np.float32)
        valid = np.ones((h, w, self.m), bool)
        for i, c in enumerate(cset.constraints):
            values[..., 3 * i : 3 * i + 3] = np.log(np.maximum(c.image, 0.0) + np.float32(self.eps))
            if c.mask is not None:
                valid[..., 3 * i : 3 * i + 3] = c.mask[..., None]
        return values, valid

    def first_order_targets(self, cset, sample_z):
        """Log targets (H, W, m) float32 with the exact constraints' photos corrected to first order.

        value_nominal(p) = value(p) m(nominal) / m(v(p), l(p)), m the sample's mean ABRDF (the mean over
        its texels of exp(U z) - eps, z = `sample_z` (n, k)) interpolated linearly in radiance with the
        same weights as the rows: what `btfdome rectify --correction first-order` writes. Texture
        Optimization compares these with the sample's nominal constraint channels.
        """
        values, _ = self.targets(cset)
        sample_z = np.asarray(sample_z, np.float64).reshape(-1, self.k)
        n_lights = self._U.shape[1]
        for r, i, (vi, vw, li, lw) in self.texel_rows:
            c = cset.constraints[i]
            nominal = [_one_weights(s, d) for s, d in ((self._views, c.view), (self._lights, c.light))]
            (nvi, nvw), (nli, nlw) = nominal
            used = (vw[:, :, None] * lw[:, None, :] > 0).ravel()
            pairs = np.unique(
                np.concatenate(
                    [
                        (vi[:, :, None] * n_lights + li[:, None, :]).ravel()[used],
                        (nvi[:, None] * n_lights + nli[None]).ravel(),
                    ]
                )
            )
            # the mean ABRDF only at the sampled pairs these weights use (the full table costs every pair)
            table = np.zeros((self._U.shape[0] * n_lights, 3))
            for p in pairs:
                table[p] = (np.exp(sample_z @ self._U[p // n_lights, p % n_lights].T) - self.eps).mean(axis=0)
            actual = sum(
                (vw[:, a] * lw[:, b])[:, None] * table[vi[:, a] * n_lights + li[:, b]]
                for a in range(3)
                for b in range(3)
            )
            mean_nominal = sum(nvw[a] * nlw[b] * table[nvi[a] * n_lights + nli[b]] for a in range(3) for b in range(3))
            ratio = mean_nominal / np.maximum(actual, _MEAN_FLOOR)
            image = np.maximum(c.image, 0.0).reshape(-1, 3) * ratio
            values[..., r : r + 3] = np.log(image + self.eps).reshape(self.size + (3,))
        return values


def _operator(cset, operator):
    """The operator to use for `cset`: `operator` if given (checked), else the one its provenance records."""
    if operator is None:
        recorded = cset.provenance.get("correction") if isinstance(cset.provenance, dict) else None
        return "exact" if recorded == EXACT_CORRECTION else "nominal"
    if operator not in OPERATORS:
        raise InputError(f"unknown constraint operator '{operator}'; choose one of {', '.join(OPERATORS)}")
    return operator


def _texel_weights(views, lights, c, i):
    """Per-texel interpolation (vi, vw, li, lw), each (H W, 3), at a constraint's actual directions."""
    if c.actual_view is None or c.actual_light is None:
        raise InputError(
            f"constraint {i} ({c.describe()}) has no actual-direction maps, so the exact per-texel "
            "operator cannot be built; rectify the photos again (btfdome rectify --correction exact)"
        )
    vi, vw = views.interpolation_weights(np.asarray(c.actual_view, np.float64).reshape(-1, 3))
    li, lw = lights.interpolation_weights(np.asarray(c.actual_light, np.float64).reshape(-1, 3))
    return vi.astype(np.int32), vw, li.astype(np.int32), lw


def _one_weights(s, direction):
    """Interpolation indices and weights (3,) of one direction."""
    idx, w = s.interpolation_weights(np.asarray(direction, np.float64)[None])
    return idx[0], w[0]
