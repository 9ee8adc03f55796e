"""The correction learned on the held-out border (synthesis.correction) against plain numpy references."""

import numpy as np
import pytest

from btfcore.directions import from_theta_phi
from synthesis import correction
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import Constraint, ConstraintSet
from synthesis.correction import (
    LEADING,
    RADIUS,
    corrected,
    correction_of,
    describe_correction,
    fit_correction,
    fit_neighbour_correction,
    neighbour_features,
    neighbourhood_features,
    principal_basis,
    residual_map,
    ridge_solve,
)

#: float64 arithmetic in a different order (Gram matrices and batches against one least-squares solve).
REFERENCE_RTOL = 1e-8
#: float32 principal coordinates against float64 ones (the projector P P^T, entry by entry).
PROJECTOR_ATOL = 1e-5
#: A covariance gathered from float32 batches against numpy's of the same float32 values in one piece.
COVARIANCE_RTOL = 1e-6


def _neighbourhood_reference(r, radius):
    """Every texel's neighbourhood by np.pad 'reflect', (H, W, (2 radius + 1)^2 m), offsets in raster order."""
    H, W = r.shape[:2]
    p = np.pad(r, ((radius, radius), (radius, radius), (0, 0)), mode="reflect")
    side = 2 * radius + 1
    return np.concatenate([p[dy : dy + H, dx : dx + W] for dy in range(side) for dx in range(side)], axis=2)


def _ridge_reference(F, Y, lam):
    """The ridge solution by least squares on the augmented system [X; sqrt(reg) I] (offset unshrunk)."""
    X = np.concatenate([F, np.ones((len(F), 1))], axis=1)
    reg = lam * np.trace(F.T @ F) / F.shape[1]
    D = np.sqrt(reg) * np.eye(X.shape[1])[:-1]
    K, *_ = np.linalg.lstsq(np.concatenate([X, D]), np.concatenate([Y, np.zeros((len(D), Y.shape[1]))]), rcond=None)
    return K


@pytest.mark.parametrize("shape", [(7, 5, 3), (2, 9, 6), (4, 4, 1)])
def test_neighbourhood_features_are_the_padded_neighbourhoods(rng, shape):
    r = rng.normal(size=shape).astype(np.float32)
    rows, cols = np.divmod(rng.permutation(shape[0] * shape[1])[:11], shape[1])
    expected = _neighbourhood_reference(r, RADIUS)[rows, cols]
    np.testing.assert_array_equal(neighbourhood_features(r, rows, cols), expected)


def test_ridge_solve_is_the_augmented_least_squares(rng):
    F, Y = rng.normal(size=(40, 6)), rng.normal(size=(40, 3))
    X = np.concatenate([F, np.ones((40, 1))], axis=1)
    for lam in (0.0, 0.01, 1.0):
        np.testing.assert_allclose(
            ridge_solve(X.T @ X, X.T @ Y, lam), _ridge_reference(F, Y, lam), rtol=1e-7, atol=1e-10
        )


def test_fit_correction_is_cross_fitted_ridge_with_the_best_weight(rng, monkeypatch):
    monkeypatch.setattr(correction, "BATCH", 13)  # batches that split both halves
    H, W, m, k = 12, 10, 2, 4
    r = rng.normal(size=(H, W, m)).astype(np.float32)
    rows, cols = np.divmod(np.arange(H * W), W)
    F = _neighbourhood_reference(r, RADIUS)[rows, cols].astype(np.float64)
    K_true = rng.normal(size=(F.shape[1] + 1, k))
    Y = correction_of(F, K_true) + 0.5 * rng.normal(size=(len(F), k))
    first = rows < H // 2
    grid = (1e-3, 1e-1, 10.0)
    K, lam, cross = fit_correction(r, rows, cols, Y, first, grid)
    sse = {}
    for g in grid:
        c = np.empty_like(Y)
        for fit, test in ((first, ~first), (~first, first)):
            c[test] = correction_of(F[test], _ridge_reference(F[fit], Y[fit], g))
        sse[g] = ((Y - c) ** 2).sum()
        if g == lam:
            np.testing.assert_allclose(cross, c, rtol=REFERENCE_RTOL, atol=1e-10)
    assert lam == min(sse, key=sse.get)
    np.testing.assert_allclose(K, _ridge_reference(F, Y, lam), rtol=REFERENCE_RTOL, atol=1e-10)
    # the features predict the errors: the fit comes near the true gain
    assert np.abs(K - K_true).max() < 0.5 * np.abs(K_true).max()


def test_residuals_that_are_zero_on_a_half_give_no_gain_from_it_and_no_error(rng):
    # no valid constraint row on the first half of the border (masked photographs): a finite fit
    H, W, m, k = 8, 6, 3, 2
    r = rng.normal(size=(H, W, m)).astype(np.float32)
    rows, cols = np.divmod(np.arange(H * W), W)
    first = rows < H // 2
    Y = rng.normal(size=(H * W, k))
    for zero in (np.ones((H, W), bool), first.reshape(H, W)):
        K, lam, cross = fit_correction(np.where(zero[..., None], 0, r), rows, cols, Y, first)
        assert np.isfinite(K).all() and np.isfinite(cross).all()
    np.testing.assert_array_equal(fit_correction(np.zeros_like(r), rows, cols, Y, first)[0][:-1], 0.0)


def test_corrected_adds_the_correction_in_batches(rng, monkeypatch):
    monkeypatch.setattr(correction, "BATCH", 5)
    r = rng.normal(size=(6, 8, 3)).astype(np.float32)
    rows, cols = np.divmod(rng.permutation(48)[:17], 8)
    x, K = rng.normal(size=(17, 4)), rng.normal(size=(9 * 3 + 1, 4))
    expected = x + _neighbourhood_reference(r, RADIUS)[rows, cols] @ K[:-1] + K[-1]
    np.testing.assert_allclose(corrected(x, r, K, rows, cols), expected, rtol=REFERENCE_RTOL)


def test_the_residual_map_is_the_photographs_minus_the_model(rng, small_sample, monkeypatch):
    monkeypatch.setattr(correction, "BATCH", 7)
    H, W = 5, 6
    images = [rng.random((H, W, 3)).astype(np.float32) + 0.1 for _ in range(2)]
    mask = rng.random((H, W)) > 0.3
    cset = ConstraintSet(
        (H, W),
        [
            Constraint("direction", from_theta_phi(0, 0), images[0], from_theta_phi(0, 0)),
            Constraint("direction", from_theta_phi(0, 0), images[1], from_theta_phi(20, 90), mask),
        ],
    )
    model = ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, cset)
    targets, valid = model.targets(cset)
    x = rng.normal(scale=0.1, size=(H, W, small_sample.components)).astype(np.float32)
    expected = targets.reshape(-1, model.m) - model.evaluate(x.reshape(-1, x.shape[-1]))
    expected = np.where(valid.reshape(-1, model.m), expected, 0.0).reshape(H, W, model.m)
    np.testing.assert_allclose(residual_map(model, x, targets, valid), expected, rtol=1e-5, atol=1e-5)


def _neighbour_features_reference(r, x):
    """Every texel's nearest-neighbour features (H, W, 9 (m + LEADING)) float64, by np.pad 'reflect'."""
    return np.concatenate([_neighbourhood_reference(r, RADIUS), _neighbourhood_reference(x[..., :LEADING], RADIUS)], 2)


def test_neighbour_features_are_the_residuals_and_the_leading_components_neighbourhoods(rng):
    r, x = rng.normal(size=(6, 7, 3)).astype(np.float32), rng.normal(size=(6, 7, LEADING + 3)).astype(np.float32)
    rows, cols = np.divmod(rng.permutation(42)[:13], 7)
    F = neighbour_features(r, x, rows, cols)
    assert F.dtype == np.float32 and F.shape == (13, 9 * (3 + LEADING))
    np.testing.assert_array_equal(F, _neighbour_features_reference(r, x)[rows, cols])


def _scales_reference(F, m):
    """Each column's mean and standard deviation (float64) over the rows of F (n, f), a residual column's
    (the first 9 m) over its non-zero rows only; no spread: scale 1."""
    centre, spread = np.zeros(F.shape[1]), np.zeros(F.shape[1])
    for j in range(F.shape[1]):
        column = F[:, j][F[:, j] != 0] if j < 9 * m else F[:, j]
        if len(column):
            centre[j], spread[j] = column.mean(), column.std()
    return centre, np.where(spread > 0, spread, 1.0)


def test_feature_scales_count_a_residual_only_where_its_row_is_valid(rng, monkeypatch):
    monkeypatch.setattr(correction, "BATCH", 7)
    r = rng.normal(size=(9, 8, 3)).astype(np.float32)
    r[..., 0] = np.where(rng.random((9, 8)) < 0.9, 0.0, 5.0 * r[..., 0])  # valid at a tenth, 5x wider there
    r[..., 2] = 0.0  # valid nowhere
    x = rng.normal(size=(9, 8, 5)).astype(np.float32)  # fewer components than LEADING
    rows, cols = np.divmod(rng.permutation(72)[:50], 8)
    centre, scale = correction.feature_scales(r, x, rows, cols)
    want_centre, want_scale = _scales_reference(_neighbour_features_reference(r, x)[rows, cols], 3)
    assert centre.shape == scale.shape == (9 * (3 + 5),)
    np.testing.assert_allclose(centre, want_centre, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(scale, want_scale, rtol=1e-6)
    assert scale[0] > 2.0 and np.all(scale[2::3][:9] == 1.0)


def _principal_reference(S, variance):
    """The leading right singular vectors (f, d) of S (n, f) centred, float64: the fewest whose squared
    singular values hold the fraction `variance` of their sum."""
    _, sv, vt = np.linalg.svd(S - S.mean(axis=0), full_matrices=False)
    share = np.cumsum(sv**2) / (sv**2).sum()
    return vt[: 1 + int(np.sum(share < variance - 1e-12))].T


@pytest.mark.parametrize("variance", [0.5, 0.9, 0.999])
def test_principal_basis_is_the_leading_singular_subspace(rng, variance):
    S = rng.normal(size=(300, 12)) * np.geomspace(4.0, 0.1, 12) + rng.normal(size=12)  # distinct variances
    basis, want = principal_basis(np.cov(S, rowvar=False), variance), _principal_reference(S, variance)
    assert basis.dtype == np.float32 and basis.shape == want.shape and basis.shape[1] < 12
    np.testing.assert_allclose(basis @ basis.T, want @ want.T, atol=PROJECTOR_ATOL)


def test_principal_basis_of_rank_deficient_features_is_their_rank_at_all_the_variance(rng):
    C = np.cov(rng.normal(size=(200, 3)) @ rng.normal(size=(3, 10)), rowvar=False)  # rank 3
    assert principal_basis(C, 1.0).shape == (10, 3)
    assert principal_basis(np.zeros((4, 4)), 1.0).shape == (4, 1)  # no variance at all: one component
    with pytest.raises(ValueError, match="variance kept"):
        principal_basis(C, 0.0)


def test_feature_covariance_gathers_the_batches(rng, monkeypatch):
    monkeypatch.setattr(correction, "BATCH", 7)
    S = rng.normal(size=(30, 4)) + 5.0
    np.testing.assert_allclose(
        correction.feature_covariance(lambda at: S[at].astype(np.float32), 30),
        np.cov(S.astype(np.float32), rowvar=False, bias=True),
        rtol=COVARIANCE_RTOL,
    )


@pytest.mark.parametrize(
    "grid, cap, split, variance",
    [((1, 3, 6), 40, 7, 1.0), ((2, 5, 200), 1000, 7, 1.0), ((50, 60), 1000, 2, 1.0), ((1, 3, 6), 40, 7, 0.8)],
    ids=["strided", "a g beyond the half", "every g beyond the smaller half", "in principal components"],
)
def test_fit_neighbour_correction_is_the_cross_fitted_mean_of_the_nearest_errors(
    rng, monkeypatch, grid, cap, split, variance
):
    """Against brute force in float64: standardized features (`_scales_reference`; a photograph row valid
    at a few texels) in the principal components of all texels' (`_principal_reference`; all of the
    variance: the features themselves, whose distances the rotation keeps), each half's texels corrected
    by the mean error of their g nearest among every j-th texel of the other half (at most `cap`), g from
    the grid (those at most the smaller half's size; none: its size) by the squared error; the fitted
    correction searches every j-th of all texels. Errors that depend on x nonlinearly (its sign, the left
    and right halves of the texels differing in kind), which the nearest-neighbour correction must
    recover."""
    monkeypatch.setattr(correction, "BATCH", 11)  # batches that split both halves
    H, W, m, k = 14, 12, 2, 3
    r = rng.normal(size=(H, W, m)).astype(np.float32)
    r[..., 1] = np.where(rng.random((H, W)) < 0.8, 0.0, r[..., 1])
    side = np.where(np.arange(W) < W // 2, 1.0, -1.0)[None, :, None]  # left and right differ in kind
    x = (side * rng.normal(size=LEADING + 2) + 0.3 * rng.normal(size=(H, W, LEADING + 2))).astype(np.float32)
    x[..., 1] = 0.0  # a constant feature: scale 1, not a division by 0
    rows, cols = np.divmod(np.flatnonzero(rng.random(H * W) < 0.8), W)
    Y = np.sign(x[rows, cols, :k]) + 0.1 * rng.normal(size=(len(rows), k))
    first = rows < split
    model, best, cross = fit_neighbour_correction(r, x, rows, cols, Y, first, grid, cap, variance)

    F = _neighbour_features_reference(r, x)[rows, cols]
    centre, scale = _scales_reference(F, m)
    keep = np.arange(len(rows))[:: -(-len(rows) // cap)] if len(rows) > cap else np.arange(len(rows))
    P = np.eye(F.shape[1]) if variance == 1 else _principal_reference((F - centre) / scale, variance)
    S = (F - centre) / scale @ P
    if variance < 1:
        assert model.basis.shape[1] < F.shape[1]
        np.testing.assert_allclose(model.basis @ model.basis.T, P @ P.T, atol=PROJECTOR_ATOL)

    def nearest_mean(test, fit, g):
        d = ((S[test][:, None] - S[fit][None]) ** 2).sum(-1)
        return Y[fit][np.argsort(d, axis=1, kind="stable")[:, :g]].mean(axis=1)

    halves = [np.flatnonzero(first), np.flatnonzero(~first)]
    fits = [h[:: -(-len(h) // cap)] if len(h) > cap else h for h in halves]
    smaller = min(len(f) for f in fits)
    expected = {}
    for g in [g for g in grid if g <= smaller] or [smaller]:
        expected[g] = np.empty(Y.shape)
        expected[g][halves[0]] = nearest_mean(halves[0], fits[1], g)
        expected[g][halves[1]] = nearest_mean(halves[1], fits[0], g)
    want = min(expected, key=lambda g: ((expected[g] - Y) ** 2).sum())
    assert best == want == model.neighbours
    np.testing.assert_allclose(cross, expected[want], rtol=REFERENCE_RTOL, atol=1e-6)
    if split == 7 and variance == 1:  # (the components left out at 0.8 hold the texel's own sign)
        assert ((cross - Y) ** 2).mean() < 0.5 * (Y**2).mean()  # the sign is learned

    assert len(model.features) == len(keep) <= cap
    new_r, new_x = (
        rng.normal(size=(5, 4, m)).astype(np.float32),
        rng.normal(size=(5, 4, LEADING + 2)).astype(np.float32),
    )
    qr, qc = np.divmod(np.arange(20), 4)
    Fq = (_neighbour_features_reference(new_r, new_x)[qr, qc] - centre) / scale @ P
    d = ((Fq[:, None] - S[keep][None]) ** 2).sum(-1)
    want_correction = Y[keep][np.argsort(d, axis=1, kind="stable")[:, :want]].mean(axis=1)
    base = rng.normal(size=(20, k))
    np.testing.assert_allclose(
        model.corrected(base, new_r, new_x, qr, qc), base + want_correction, rtol=1e-5, atol=1e-5
    )


def test_fit_neighbour_correction_refuses_an_empty_half(rng):
    r, x = rng.normal(size=(4, 4, 1)).astype(np.float32), rng.normal(size=(4, 4, 8)).astype(np.float32)
    rows, cols = np.divmod(np.arange(16), 4)
    with pytest.raises(ValueError, match="two halves"):
        fit_neighbour_correction(r, x, rows, cols, rng.normal(size=(16, 2)), np.ones(16, bool))


def test_a_correction_record_is_described_by_its_kind():
    assert describe_correction({"kind": "neighbours", "neighbours": 16, "radius": 1, "leading": LEADING}) == (
        "nearest-neighbour correction (the mean error of the 16 most similar border texels)"
    )
    assert describe_correction({"kind": "linear", "ridge": 0.1, "radius": 1}) == "linear correction"
    assert describe_correction({"ridge": 0.1, "radius": 1}) == "linear correction"  # written before the kinds
    combined = {"kind": "combined", "linear_weight": 0.25, "ridge": 0.1, "neighbours": 8, "radius": 1, "leading": 8}
    want = (
        "combined correction (0.25 linear, 0.75 nearest-neighbour: the mean error of the 8 most similar border texels)"
    )
    assert describe_correction(combined) == want
