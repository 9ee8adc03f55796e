"""The exact per-texel constraint operator: rows of U interpolated at each texel's actual directions.

Synthetic BTFs (random U, eigen-textures) "photographed" through per-texel rows check the model and the
blend against plain per-texel loops; simulated outside photos rectified with `--correction exact` check
the whole flow through the command line (rectify -> enlarge).
"""

import json

import numpy as np
import pytest

import synthesis.blend
from btfcore.directions import Sampling, sampling, to_theta_phi
from btfcore.errors import InputError
from pipeline.cli import main
from simulators.outside import photograph_board, photograph_large_sample
from synthesis.blend import constrained_blend
from synthesis.btf import CompressedBTF
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import Constraint, ConstraintSet, read_constraint_set

#: Issue 3's bar, here for per-texel photographs: relative residual after the exact-operator blend.
RELATIVE_RESIDUAL = 1e-4
#: The nominal operator misses per-texel photographs by at least this relative residual somewhere.
NOMINAL_MISS = 1e-2
#: Per-texel rows against the plain loop, and the batched blends against per-texel KKT / normal equations.
ROWS_ATOL = 1e-12
BLEND_ATOL = 1e-8
#: Synthetic grid, components, eps, and the largest offset of the actual directions from the nominal ones.
GRID, K, EPS = (18, 22), 16, 1e-3
OFFSET = 0.12  # about 7 degrees, as a camera and light three board sides away give
#: (view, light) nominal pairs as indices into dome1-13: top/top, 30/30 opposite, 30 view/top light.
PAIRS = [(0, 0), (1, 7), (4, 0)]


def _tilted(nominal, field):
    """Unit vectors (H, W, 3): `nominal` (3,) tilted by the tangent offsets `field` (H, W, 2)."""
    d = nominal + np.concatenate([field, np.zeros(field.shape[:2] + (1,))], axis=-1)
    d[..., 2] = np.abs(d[..., 2])
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _smooth_field(rng, shape):
    """A smooth offset field (H, W, 2) of magnitude up to OFFSET, like a camera at a finite distance."""
    rows, cols = np.meshgrid(np.linspace(-1, 1, shape[0]), np.linspace(-1, 1, shape[1]), indexing="ij")
    a = rng.uniform(-1, 1, (2, 3))
    field = np.stack([a[i, 0] + a[i, 1] * cols + a[i, 2] * rows for i in range(2)], axis=-1)
    return OFFSET * field / np.abs(field).max()


def _plain_rows(U, views, lights, view, light):
    """(3, k): U interpolated at one (view, light), one weight pair at a time."""
    vi, vw = views.interpolation_weights(view)
    li, lw = lights.interpolation_weights(light)
    return sum(vw[a] * lw[b] * U[vi[a], li[b]] for a in range(3) for b in range(3))


def _plain_operator(U, dirs, cset):
    """(H W, m, k): every texel's rows by the plain loop (the reference of `ConstraintModel.rows`)."""
    s = Sampling.from_directions("dirs", dirs)
    rows = []
    for c in cset.constraints:
        av, al = c.actual_view.reshape(-1, 3), c.actual_light.reshape(-1, 3)
        rows.append([_plain_rows(U, s, s, av[p], al[p]) for p in range(len(av))])
    return np.concatenate([np.asarray(r) for r in rows], axis=1)


#: Seeds the synthetic BTF, made once for the module: its photographs go through the plain per-texel loop
#: (`_plain_operator`), the reference, which takes seconds; the properties checked on it hold for any draw.
SYNTHETIC_SEED = 13


@pytest.fixture(scope="module")
def synthetic():
    """Random U (13, 13, 3, K) on dome1-13, true eigen-textures (H W, K), a per-texel "photographed" set
    (read only: the tests share it)."""
    rng = np.random.default_rng(SYNTHETIC_SEED)
    dirs = sampling("dome1-13").directions
    U = rng.normal(scale=0.3, size=(13, 13, 3, K))
    z = rng.normal(size=(GRID[0] * GRID[1], K))
    constraints = [
        Constraint(
            "direction",
            dirs[v],
            np.zeros(GRID + (3,), np.float32),
            dirs[l],
            actual_view=_tilted(dirs[v], _smooth_field(rng, GRID)),
            actual_light=_tilted(dirs[l], _smooth_field(rng, GRID)),
        )
        for v, l in PAIRS
    ]
    cset = ConstraintSet(GRID, constraints, {"correction": "exact"})
    A = _plain_operator(U, dirs, cset)
    photos = np.exp(np.einsum("nmk,nk->nm", A, z)) - EPS
    for i, c in enumerate(constraints):
        c.image = photos[:, 3 * i : 3 * i + 3].reshape(GRID + (3,)).astype(np.float32)
    return {"U": U, "dirs": dirs, "z": z, "cset": cset, "A": A}


def _model(s, operator=None):
    return ConstraintModel(s["U"], s["dirs"], s["dirs"], EPS, s["cset"], operator)


def _relative_residual(A, x, b):
    return np.abs(np.einsum("nmk,nk->nm", A, x) - b).max(axis=1) / np.abs(b).max(axis=1)


def test_per_texel_rows_are_u_interpolated_at_the_actual_directions(synthetic, rng):
    model = _model(synthetic)
    assert model.operator == "exact" and model.per_texel
    texels = rng.choice(GRID[0] * GRID[1], 50, replace=False)
    np.testing.assert_allclose(model.rows(texels), synthetic["A"][texels], atol=ROWS_ATOL)
    z = synthetic["z"][texels]
    np.testing.assert_allclose(
        model.evaluate(z, texels), np.einsum("nmk,nk->nm", synthetic["A"][texels], z), atol=ROWS_ATOL
    )
    np.testing.assert_allclose(model.jacobian(z, texels), synthetic["A"][texels], atol=ROWS_ATOL)
    # Without texels (the sample's own channels for Texture Optimization): the nominal rows.
    np.testing.assert_allclose(model.evaluate(z), z @ model.A.T, atol=ROWS_ATOL)
    nominal = _model(synthetic, "nominal")
    assert not nominal.per_texel
    np.testing.assert_allclose(nominal.evaluate(z, texels), z @ model.A.T, atol=ROWS_ATOL)


def test_exact_blend_matches_a_per_texel_kkt_reference(synthetic, rng):
    model = _model(synthetic)
    targets, valid = model.targets(synthetic["cset"])
    texels = rng.choice(GRID[0] * GRID[1], 40, replace=False)
    b = targets.reshape(-1, model.m)[texels].astype(np.float64)
    valid = valid.reshape(-1, model.m)[texels].copy()
    valid[:10, 3:6] = False
    b1, b2 = rng.normal(size=(2, len(texels), K))
    x, worst = constrained_blend(b1, b2, model, b, alpha=2.0, beta=1.0, valid=valid, texels=texels)
    x0 = (2 * b1 + b2) / 3
    for n, p in enumerate(texels):
        A = synthetic["A"][p]
        # An invalid row keeps the value x0 gives it: the row's constraint is A_row x = A_row x0.
        target = np.where(valid[n], b[n], A @ x0[n])
        kkt = np.block([[3 * np.eye(K), A.T], [A, np.zeros((model.m, model.m))]])
        ref = np.linalg.lstsq(kkt, np.concatenate([2 * b1[n] + b2[n], target]), rcond=None)[0][:K]
        np.testing.assert_allclose(x[n], ref, atol=BLEND_ATOL)
    assert worst < 1e-8


def test_soft_exact_blend_is_the_per_texel_map_estimate(synthetic, rng):
    model = _model(synthetic)
    targets, _ = model.targets(synthetic["cset"])
    texels = rng.choice(GRID[0] * GRID[1], 30, replace=False)
    b = targets.reshape(-1, model.m)[texels].astype(np.float64)
    prior, noise = rng.uniform(0.1, 2.0, K), 0.05
    x0 = rng.normal(size=(len(texels), K))
    x, _ = constrained_blend(x0, x0, model, b, noise=noise, prior=prior, texels=texels)
    for n, p in enumerate(texels):
        A = synthetic["A"][p]
        lhs = np.diag(1.0 / prior) + A.T @ A / noise**2
        np.testing.assert_allclose(x[n], np.linalg.solve(lhs, x0[n] / prior + A.T @ b[n] / noise**2), atol=BLEND_ATOL)


def test_exact_operator_meets_per_texel_photographs_where_the_nominal_one_does_not(synthetic, rng, monkeypatch):
    model = _model(synthetic)
    targets, valid = model.targets(synthetic["cset"])
    b = targets.reshape(-1, model.m).astype(np.float64)
    z = synthetic["z"]
    b1, b2 = z + rng.normal(scale=0.5, size=(2,) + z.shape)
    x, _ = constrained_blend(b1, b2, model, b, valid=valid.reshape(-1, model.m))
    residual = _relative_residual(synthetic["A"], x, b)
    assert residual.max() < RELATIVE_RESIDUAL, residual.max()
    # The same photographs through the nominal rows: met at the nominal directions, not at the actual ones.
    nominal, _ = constrained_blend(b1, b2, _model(synthetic, "nominal"), b)
    assert _relative_residual(synthetic["A"], nominal, b).max() > NOMINAL_MISS
    # Batches of a few texels give the same answer as one batch (memory is bounded, not the result).
    monkeypatch.setattr(synthesis.blend, "MAX_ROW_ELEMENTS", 7 * model.m * K)
    small, _ = constrained_blend(b1, b2, model, b, valid=valid.reshape(-1, model.m))
    np.testing.assert_allclose(small, x, atol=1e-12)


def test_mean_and_exact_direction_constraints_together_converge(synthetic, rng):
    s = synthetic
    c = s["cset"].constraints[0]
    mean_of = np.exp(np.einsum("lck,nk->nlc", s["U"][0], s["z"])).mean(axis=1) - EPS
    mean = Constraint("mean", c.view, mean_of.reshape(GRID + (3,)).astype(np.float32))
    cset = ConstraintSet(GRID, [c, mean], {"correction": "exact"})
    model = ConstraintModel(s["U"], s["dirs"], s["dirs"], EPS, cset)
    assert model.per_texel and not model.is_linear
    targets, _ = model.targets(cset)
    texels = rng.choice(GRID[0] * GRID[1], 60, replace=False)
    b = targets.reshape(-1, model.m)[texels].astype(np.float64)
    start = s["z"][texels] + rng.normal(scale=0.2, size=(len(texels), K))
    x, worst = constrained_blend(start, start, model, b, texels=texels)
    assert worst < 1e-6
    np.testing.assert_allclose(np.einsum("nmk,nk->nm", s["A"][texels][:, :3], x), b[:, :3], atol=1e-6)


def test_first_order_targets_are_the_photo_times_the_mean_abrdf_ratio(synthetic, rng):
    model = _model(synthetic)
    s = synthetic
    sample_z = rng.normal(size=(40, K))
    got = model.first_order_targets(s["cset"], sample_z).reshape(-1, model.m)
    views = Sampling.from_directions("dirs", s["dirs"])

    def mean_abrdf(view, light):
        vi, vw = views.interpolation_weights(view)
        li, lw = views.interpolation_weights(light)
        return sum(
            vw[a] * lw[b] * (np.exp(sample_z @ s["U"][vi[a], li[b]].T) - EPS).mean(axis=0)
            for a in range(3)
            for b in range(3)
        )

    for i, c in enumerate(s["cset"].constraints):
        for p in rng.choice(GRID[0] * GRID[1], 5, replace=False):
            ratio = mean_abrdf(c.view, c.light) / mean_abrdf(
                c.actual_view.reshape(-1, 3)[p], c.actual_light.reshape(-1, 3)[p]
            )
            expected = np.log(c.image.reshape(-1, 3)[p] * ratio + EPS)
            np.testing.assert_allclose(got[p, 3 * i : 3 * i + 3], expected, rtol=1e-5)


def test_first_order_targets_where_a_vertex_has_zero_weight(synthetic, rng):
    """Actual directions halfway between sampled directions 0 and 1: the third vertex of their triangle
    (12) has weight 0 and a higher index than every pair used, and the mean ABRDF table must still hold it
    (a demo run found a table one pair short)."""
    s = synthetic
    mid = s["dirs"][0] + s["dirs"][1]
    mid = np.broadcast_to(mid / np.linalg.norm(mid), GRID + (3,)).copy()
    image = rng.uniform(0.1, 1.0, GRID + (3,)).astype(np.float32)
    cset = ConstraintSet(
        GRID,
        [Constraint("direction", s["dirs"][0], image, s["dirs"][0], actual_view=mid, actual_light=mid)],
        {"correction": "exact"},
    )
    model = ConstraintModel(s["U"], s["dirs"], s["dirs"], EPS, cset)
    sample_z = rng.normal(size=(40, K))
    got = model.first_order_targets(cset, sample_z).reshape(-1, 3)
    mean = lambda v, l: (np.exp(sample_z @ s["U"][v, l].T) - EPS).mean(axis=0)
    actual = sum(0.25 * mean(v, l) for v in (0, 1) for l in (0, 1))
    expected = np.log(image.reshape(-1, 3) * (mean(0, 0) / actual) + EPS)
    np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_bad_operators_are_named(synthetic):
    with pytest.raises(InputError, match="unknown constraint operator 'best'"):
        _model(synthetic, "best")
    bare = ConstraintSet(
        GRID,
        [Constraint("direction", synthetic["dirs"][0], np.ones(GRID + (3,), np.float32), synthetic["dirs"][0])],
        {"correction": "exact"},
    )
    with pytest.raises(
        InputError,
        match=r"constraint 0 \(direction view 0.0,0.0 light 0.0,0.0\) has no "
        "actual-direction maps",
    ):
        ConstraintModel(synthetic["U"], synthetic["dirs"], synthetic["dirs"], EPS, bare)
    with pytest.raises(ValueError, match="pass their texel indices"):
        constrained_blend(np.zeros((3, K)), np.zeros((3, K)), _model(synthetic), np.zeros((3, 9)))


# --- the whole flow on simulated outside photos: btfdome rectify --correction exact -> btfdome enlarge ---

PHOTO_LARGE, PHOTO_AT, CAMERA_SIZE = (64, 64), (16, 16), (640, 480)
#: (view, light) indices into dome1-25: top/top (flash), 30/30 opposite (point light).
PHOTO_PAIRS = [(0, 0), (3, 9)]
#: The first-order targets synthesis computes against those rectify writes (float32 images, log units).
FIRST_ORDER_ATOL = 1e-5


def _angles(d):
    t, p = to_theta_phi(np.asarray(d))
    return f"{float(t):.6f},{float(p):.6f}"


@pytest.fixture(scope="module")
def photos(tmp_path_factory, leather_scene64):
    tmp = tmp_path_factory.mktemp("exact-photos")
    truth, region, holder = leather_scene64(tmp)
    assert (truth.height, truth.width) == PHOTO_LARGE and (region.x, region.y) == PHOTO_AT
    board = [
        "--squares",
        f"{holder.squares[0]}x{holder.squares[1]}",
        "--square-mm",
        str(holder.square_mm),
        "--marker-mm",
        str(holder.marker_mm),
    ]
    boards = photograph_board(tmp / "boards", holder, camera_size=CAMERA_SIZE, count=8, seed=3, progress=False)
    assert main(["calibrate", "camera", str(boards[0].parent), *board, "--out", str(tmp / "calibration.json")]) == 0
    shots = photograph_large_sample(
        tmp / "truth.zarr", tmp / "shots", PHOTO_PAIRS, camera_size=CAMERA_SIZE, seed=7, holder=holder, progress=False
    )
    args = [
        "rectify",
        *[str(s["path"]) for s in shots],
        "--calibration",
        str(tmp / "calibration.json"),
        "--sample",
        str(tmp / "sample.btf"),
        "--nominal",
        *[f"{_angles(s['nominal_view'])}/{_angles(s['nominal_light'])}" for s in shots],
        *[
            f"--light-position={'flash' if s['flash'] else ','.join(f'{v:.9f}' for v in s['light_pos_m'])}"
            for s in shots
        ],
        "--texels",
        f"{PHOTO_LARGE[1]}x{PHOTO_LARGE[0]}",
        "--sample-at",
        f"{PHOTO_AT[0]},{PHOTO_AT[1]}",
        *board,
    ]
    for correction in ("first-order", "exact"):
        assert main(args + ["--correction", correction, "--out", str(tmp / correction)]) == 0
    return {"tmp": tmp, "sample": CompressedBTF(tmp / "sample.btf")}


def test_rectify_exact_records_the_operator_and_keeps_the_photo_uncorrected(photos):
    exact = read_constraint_set(photos["tmp"] / "exact")
    first = read_constraint_set(photos["tmp"] / "first-order")
    assert exact.provenance["correction"] == "exact"
    assert [f["correction"] for f in exact.provenance["photos"]] == ["exact"] * len(PHOTO_PAIRS)
    sample = photos["sample"]
    model = ConstraintModel(sample.U, sample.view_dirs, sample.light_dirs, sample.eps, exact)
    assert model.operator == "exact" and model.per_texel
    # Synthesis's first-order targets from the uncorrected photo are what rectify's first order writes.
    z = np.asarray(sample.SV[:], np.float64).reshape(sample.components, -1).T
    got = model.first_order_targets(exact, z)
    expected, _ = model.targets(first)
    for i, (c, f) in enumerate(zip(exact.constraints, first.constraints)):
        np.testing.assert_array_equal(c.mask, f.mask)
        np.testing.assert_allclose(
            got[c.mask][:, 3 * i : 3 * i + 3], expected[c.mask][:, 3 * i : 3 * i + 3], atol=FIRST_ORDER_ATOL
        )
        assert not np.allclose(c.image[c.mask], f.image[c.mask], rtol=1e-3)  # the photo itself is uncorrected


def test_enlarge_meets_the_uncorrected_photos_through_the_exact_operator(photos, tmp_path, capsys):
    tmp = photos["tmp"]
    capsys.readouterr()
    assert (
        main(
            [
                "enlarge",
                str(tmp / "sample.btf"),
                str(tmp / "exact"),
                "--size",
                f"{PHOTO_LARGE[1]}x{PHOTO_LARGE[0]}",
                "--sample-at",
                f"{PHOTO_AT[0]},{PHOTO_AT[1]}",
                "--max-rounds",
                "1",
                "--blend-noise",
                "0",
                "--alpha",
                "3",
                "--holdout",
                "0",
                "--blend-prior",
                "sample",
                "--out",
                str(tmp_path / "big.btf"),
                "--json",
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert result["operator"] == "exact"
    big = CompressedBTF(tmp_path / "big.btf")
    assert big.provenance["operator"] == "exact"
    cset = read_constraint_set(tmp / "exact")
    model = ConstraintModel(big.U, big.view_dirs, big.light_dirs, big.eps, cset)
    targets, valid = model.targets(cset)
    outside = np.ones(PHOTO_LARGE, bool)
    outside[PHOTO_AT[1] : PHOTO_AT[1] + PHOTO_LARGE[0] // 2, PHOTO_AT[0] : PHOTO_AT[0] + PHOTO_LARGE[1] // 2] = False
    keep = (outside[..., None] & valid).reshape(-1, model.m).all(axis=1)
    z = np.asarray(big.SV[:], np.float64).reshape(model.k, -1).T
    b = targets.reshape(-1, model.m).astype(np.float64)[keep]
    residual = np.abs(model.evaluate(z[keep], np.flatnonzero(keep)) - b).max(axis=1) / np.abs(b).max(axis=1)
    # issue 14: texels the exact blend throws out of the sample's range are reset (counted), the rest meet it
    assert keep.mean() > 0.5 and (residual >= RELATIVE_RESIDUAL).sum() <= result["texels_reset"] < keep.sum() / 2
    # The nominal rows do not meet these photos: the per-texel operator is what the blend used.
    nominal = np.abs(z[keep] @ model.A.T - b).max(axis=1) / np.abs(b).max(axis=1)
    assert nominal.max() > NOMINAL_MISS
