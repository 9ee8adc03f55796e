import numpy as np
import pytest

from synthesis.blend import constrained_blend
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import extract_constraints
from synthesis.nearest import k_nearest_numpy, k_nearest_reference, nearest_kdtree, nearest_numpy, nearest_reference

#: Issue 3: after the blend every texel meets its direction constraints to this relative residual.
RELATIVE_RESIDUAL = 1e-4
#: Searches agree on squared distances to this relative tolerance (float32 results of float64 or BLAS sums).
DISTANCE_RTOL = 1e-5
#: The vectorized linear blend and a per-texel KKT reference agree this closely (A A^T has condition ~1e5).
BLEND_ATOL = 1e-6


def _model(sample, truth, kind):
    cset = extract_constraints(truth, kind, seed=2, progress=False)
    model = ConstraintModel(sample.U, sample.view_dirs, sample.light_dirs, sample.eps, cset)
    targets, valid = model.targets(cset)
    return model, targets.reshape(-1, model.m), valid.reshape(-1, model.m)


def _per_texel_reference(b1, b2, A, b, alpha, beta):
    """Eqs. 4-6 one texel at a time: minimize alpha|x-b1|^2 + beta|x-b2|^2 s.t. A x = b via the KKT system."""
    k, m = A.shape[1], A.shape[0]
    out = np.empty_like(b1)
    for i in range(len(b1)):
        kkt = np.block([[(alpha + beta) * np.eye(k), A.T], [A, np.zeros((m, m))]])
        rhs = np.concatenate([alpha * b1[i] + beta * b2[i], b[i]])
        out[i] = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:k]
    return out


def test_linear_blend_meets_the_constraints_and_matches_the_reference(small_sample, large_truth, rng):
    model, b, _ = _model(small_sample, large_truth, "random10")
    n = 50
    b1 = rng.normal(size=(n, model.k))
    b2 = rng.normal(size=(n, model.k))
    x, worst = constrained_blend(b1, b2, model, b[:n], alpha=2.0, beta=1.0)
    residual = np.abs(model.evaluate(x) - b[:n]).max(axis=1) / np.abs(b[:n]).max(axis=1)
    assert residual.max() < RELATIVE_RESIDUAL and worst < 1e-6
    np.testing.assert_allclose(x, _per_texel_reference(b1, b2, model.A, b[:n], 2.0, 1.0), atol=BLEND_ATOL)


def test_mean_blend_converges_on_the_nonlinear_constraint(small_sample, large_truth, rng):
    model, b, _ = _model(small_sample, large_truth, "mean")
    z = np.asarray(small_sample.SV[:]).reshape(model.k, -1).T[:200]
    x, worst = constrained_blend(z + rng.normal(scale=0.3, size=z.shape), z, model, b[:200])
    assert worst < 1e-6
    assert np.abs(model.evaluate(x) - b[:200]).max() < 1e-6


def test_invalid_texels_are_left_alone(small_sample, large_truth, rng):
    model, b, valid = _model(small_sample, large_truth, "top")
    z = rng.normal(size=(10, model.k))
    valid = valid[:10].copy()
    valid[:5] = False
    x, _ = constrained_blend(z, z, model, b[:10], valid=valid)
    np.testing.assert_allclose(x[:5], z[:5])
    assert np.abs(model.evaluate(x[5:]) - b[5:10]).max() < 1e-8


@pytest.mark.parametrize("block", [1, 7, 64, 256])
def test_blocked_search_matches_the_plain_reference(rng, block):
    q = rng.normal(size=(97, 12)).astype(np.float32)
    c = rng.normal(size=(301, 12)).astype(np.float32)
    idx, dist = nearest_numpy(q, c, block=block)
    ref_idx, ref_dist = nearest_reference(q, c)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("workers", [2, 3])
def test_blocked_search_on_worker_threads_is_the_one_threads_result(rng, workers):
    """The blocks shared by worker threads (each with one BLAS thread) give bit for bit the result of one
    thread, and the plain reference's neighbours; a last block shorter than the others included."""
    q = rng.normal(size=(1000, 24)).astype(np.float32)
    c = rng.normal(size=(700, 24)).astype(np.float32)
    one = nearest_numpy(q, c, block=64, workers=1)
    many = nearest_numpy(q, c, block=64, workers=workers)
    np.testing.assert_array_equal(many[0], one[0])
    np.testing.assert_array_equal(many[1], one[1])
    ref_idx, ref_dist = nearest_reference(q, c)
    np.testing.assert_array_equal(many[0], ref_idx)
    np.testing.assert_allclose(many[1], ref_dist, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("block, workers, k", [(1, 1, 5), (7, 2, 1), (64, 3, 16), (64, 2, 100), (64, 2, 301)])
def test_k_nearest_search_matches_the_plain_reference(rng, block, workers, k):
    """The k nearest in order, every distance to float32 rounding; the same index wherever the next
    distance in the reference's order is not a near-tie (k = 100: numpy's argpartition leaves them unsorted;
    k = all candidates: the sort, not a partition)."""
    q = rng.normal(size=(97, 12)).astype(np.float32)
    c = rng.normal(size=(301, 12)).astype(np.float32)
    idx, dist = k_nearest_numpy(q, c, k, block=block, workers=workers)
    ref_idx, ref_dist = k_nearest_reference(q, c, k)
    assert idx.shape == dist.shape == (97, k) and idx.dtype == np.int64 and dist.dtype == np.float32
    np.testing.assert_allclose(dist, ref_dist, rtol=DISTANCE_RTOL, atol=DISTANCE_RTOL)
    full = k_nearest_reference(q, c, min(k + 1, len(c)))[1]
    gaps = np.diff(np.concatenate([full, np.full((len(q), 1), np.inf)], axis=1)[:, : k + 1], axis=1)
    gaps = np.minimum(gaps, np.concatenate([np.full((len(q), 1), np.inf), gaps[:, :-1]], axis=1))
    clear = gaps > DISTANCE_RTOL * np.maximum(ref_dist, 1.0)
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(idx[clear], ref_idx[clear])
    np.testing.assert_array_equal(idx[:, 0], nearest_numpy(q, c, block=block, workers=workers)[0])


def test_k_nearest_search_refuses_more_neighbours_than_candidates(rng):
    with pytest.raises(ValueError, match="nearest of 3 candidates"):
        k_nearest_numpy(rng.normal(size=(2, 4)), rng.normal(size=(3, 4)), 4)


@pytest.mark.parametrize("decay", [1.0, 0.8])
def test_kdtree_search_matches_the_plain_reference(rng, decay):
    """Exact: the nearest distance of every query; the same index wherever the runner-up is not a near-tie."""
    scale = decay ** np.arange(24)
    q = (rng.normal(size=(500, 24)) * scale).astype(np.float32)
    c = (rng.normal(size=(2000, 24)) * scale).astype(np.float32)
    idx, dist = nearest_kdtree(q, c)
    ref_idx, ref_dist = nearest_reference(q, c)
    np.testing.assert_allclose(dist, ref_dist, rtol=DISTANCE_RTOL)
    d = ((q[:, None, :].astype(np.float64) - c[None]) ** 2).sum(-1)
    runner_up = np.partition(d, 1, axis=1)[:, 1]
    clear = runner_up - ref_dist > DISTANCE_RTOL * ref_dist
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(idx[clear], ref_idx[clear])
    assert idx.dtype == np.int64 and dist.dtype == np.float32


def test_opencl_search_matches_numpy_on_pocl(rng):
    from synthesis.opencl import OpenCLNearest, find_device

    device = find_device()
    assert device is not None, "the pocl-binary-distribution wheel provides a CPU OpenCL device"
    search = OpenCLNearest(device)
    q = rng.normal(size=(130, 24)).astype(np.float32)
    c = rng.normal(size=(1000, 24)).astype(np.float32)
    idx, dist = search(q, c)
    ref_idx, ref_dist = nearest_numpy(q, c)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-4, atol=1e-4)


def test_backends_are_chosen_and_checked():
    from btfcore.errors import InputError
    from synthesis.opencl import backend_nearest

    assert backend_nearest("numpy")[1] == "numpy"
    assert backend_nearest("kdtree")[1] == "kdtree"
    auto = backend_nearest("auto")[1]
    assert auto == "numpy" or auto.startswith("opencl:")
    assert backend_nearest("opencl")[1].startswith("opencl:")
    with pytest.raises(InputError, match="auto, kdtree, numpy, opencl"):
        backend_nearest("cuda")


def test_soft_blend_is_the_map_estimate(small_sample, large_truth, rng):
    """noise > 0: x minimizes (x - x0)^T P^-1 (x - x0) + |A x - b|^2 / noise^2 (normal equations per texel)."""
    model, b, _ = _model(small_sample, large_truth, "random10")
    n, noise = 20, 0.05
    prior = rng.uniform(0.1, 2.0, model.k)
    x0 = rng.normal(size=(n, model.k))
    x, _ = constrained_blend(x0, x0, model, b[:n], noise=noise, prior=prior)
    A = model.A
    lhs = np.diag(1.0 / prior) + A.T @ A / noise**2
    expected = np.linalg.solve(lhs, (x0 / prior + b[:n] @ A / noise**2).T).T
    np.testing.assert_allclose(x, expected, atol=1e-8)


def test_soft_mean_blend_solves_the_nonlinear_map_problem(small_sample, large_truth, rng):
    model, b, _ = _model(small_sample, large_truth, "mean")
    z = np.asarray(small_sample.SV[:]).reshape(model.k, -1).T[:50].astype(np.float64)
    x0 = z + rng.normal(scale=0.2, size=z.shape)
    noise = 0.05
    x, _ = constrained_blend(x0, x0, model, b[:50], noise=noise)
    # Stationarity of the MAP objective: (x - x0) + J^T (g(x) - b) / noise^2 = 0.
    grad = (x - x0) + np.einsum("nmk,nm->nk", model.jacobian(x), model.evaluate(x) - b[:50]) / noise**2
    assert np.abs(grad).max() < 1e-5


def _covariance(rng, k):
    q = rng.normal(size=(k, k))
    return q @ q.T / k + 0.1 * np.eye(k)


def test_soft_blend_with_row_noise_and_a_full_prior_is_the_map_estimate(small_sample, large_truth, rng):
    """Per-row noise N (m,) and a full prior P (k, k): the normal equations
    (P^-1 + A^T N^-1 A) x = P^-1 x0 + A^T N^-1 b per texel, for the nominal and the per-texel path."""
    model, b, _ = _model(small_sample, large_truth, "random10")
    n = 20
    noise = rng.uniform(0.02, 0.2, model.m)
    prior = _covariance(rng, model.k)
    x0 = rng.normal(size=(n, model.k))
    x, _ = constrained_blend(x0, x0, model, b[:n], noise=noise, prior=prior)
    A, inv = model.A, np.linalg.inv(prior)
    lhs = inv + A.T @ (A / noise[:, None] ** 2)
    expected = np.linalg.solve(lhs, (x0 @ inv + (b[:n] / noise**2) @ A).T).T
    np.testing.assert_allclose(x, expected, atol=1e-8)


def test_soft_mean_blend_with_row_noise_and_a_full_prior_is_stationary(small_sample, large_truth, rng):
    model, b, _ = _model(small_sample, large_truth, "mean")
    z = np.asarray(small_sample.SV[:]).reshape(model.k, -1).T[:50].astype(np.float64)
    x0 = z + rng.normal(scale=0.2, size=z.shape)
    noise = rng.uniform(0.03, 0.1, model.m)
    prior = _covariance(rng, model.k)
    x, _ = constrained_blend(x0, x0, model, b[:50], noise=noise, prior=prior)
    # P^-1 (x - x0) + J^T N^-1 (g(x) - b) = 0
    r = (model.evaluate(x) - b[:50]) / noise**2
    grad = (x - x0) @ np.linalg.inv(prior) + np.einsum("nmk,nm->nk", model.jacobian(x), r)
    assert np.abs(grad).max() < 1e-5


#: The solved gain and the pseudo-inverse's agree this closely (relative; M has condition below ~1e4 here).
GAIN_RTOL = 1e-9


@pytest.mark.parametrize("prior_kind", ["diagonal", "full"])
def test_solved_gain_equals_the_pseudo_inverse_reference(rng, prior_kind):
    """With noise > 0 everywhere the gain is solved, not pseudo-inverted: the same matrix, batched and single,
    and the same product with a residual when only that is solved for."""
    from synthesis.blend import _gain, _gain_times

    n, m, k = 7, 12, 20
    rows = rng.normal(size=(n, m, k))
    prior = rng.uniform(0.1, 2.0, k) if prior_kind == "diagonal" else _covariance(rng, k)
    noise2 = rng.uniform(0.01, 0.1, m) ** 2
    for A in (rows, rows[0]):
        AP = A * prior if prior.ndim == 1 else A @ prior
        M = AP @ np.swapaxes(A, -1, -2) + np.diag(noise2)
        reference = np.swapaxes(AP, -1, -2) @ np.linalg.pinv(M, hermitian=True)
        np.testing.assert_allclose(_gain(A, prior, noise2, 0.0), reference, rtol=GAIN_RTOL, atol=0)
    r = rng.normal(size=(n, m))
    expected = np.einsum("nkm,nm->nk", _gain(rows, prior, noise2, 0.0), r)
    np.testing.assert_allclose(_gain_times(rows, prior, noise2, 0.0, r), expected, rtol=GAIN_RTOL, atol=0)
    # a zero noise or a truncation keeps the pseudo-inverse (singular A P A^T stays allowed)
    singular = np.concatenate([rows[0, :3], rows[0, :3]])
    gain = _gain(singular, np.ones(k), np.zeros(6), 0.0)
    assert np.all(np.isfinite(gain))
