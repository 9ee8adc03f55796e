from concurrent.futures import Future
from dataclasses import replace

import numpy as np
import pytest

import synthesis.enlarge
import synthesis.statistical
import synthesis.texture_optimization
from btfcore.errors import InputError
from synthesis.baselines import tile
from synthesis.btf import BTFWriter, CompressedBTF
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import ConstraintSet, extract_constraints
from synthesis.enlarge import (
    FLOAT32_LOG_LIMIT,
    MAX_LOG_RADIANCE,
    EnlargeParams,
    enlarge,
    finite_box,
    texels_outside_sample,
)
from synthesis.evaluate import abrdf_rmse
from synthesis.statistical import PSParams, SampleStatistics, impose_statistics, statistics_distance
from synthesis.texture_optimization import TOParams, free_patches, grid_positions, schedule, texture_optimization
from tests.synthesis.conftest import AT, LARGE, SMALL

#: Issue 3: after the blend every texel meets its direction constraints to this relative residual.
RELATIVE_RESIDUAL = 1e-4
#: Relative noise (log radiance, standard deviation) put on photographs to make an exact blend diverge.
PHOTO_NOISE = 0.2
#: The self-estimate on the 64x64 test setup is within this fraction of the true error (measured: see the
#: test's output; the benchmark measures it at the paper's sizes, docs/benchmarks.md).
SELF_ESTIMATE_TOLERANCE = 0.35


@pytest.fixture(scope="module")
def random10(large_truth):
    return extract_constraints(large_truth, "random10", seed=1, progress=False)


@pytest.fixture(scope="module")
def to_run(tmp_path_factory, small_sample, random10):
    """Texture Optimization alone with the default parameters (4x4 and 2x2 refinement passes included), made
    once for the tests that look at that run: (path, result)."""
    path = tmp_path_factory.mktemp("to") / "to.btf"
    return path, _enlarge(small_sample, random10, path, stages="to")


def _enlarge(sample, cset, out, **params):
    """`enlarge` of `sample` to LARGE at AT with EnlargeParams(**params), without a progress bar."""
    return enlarge(sample, cset, out, size=LARGE, sample_at=AT, params=EnlargeParams(**params), progress=False)


def test_grid_positions_cover_the_whole_size():
    assert grid_positions(20, 8, 2).tolist() == [0, 2, 4, 6, 8, 10, 12]
    assert grid_positions(21, 8, 4).tolist() == [0, 4, 8, 12, 13]


@pytest.mark.parametrize(("patch", "stride"), [(8, 2), (4, 2), (2, 1)])
def test_free_patches_are_those_that_reach_a_texel_that_is_not_kept(patch, stride):
    kept = np.random.default_rng(7).random((23, 29)) < 0.97
    kept[4:16, 6:22] = True
    gy, gx = np.meshgrid(grid_positions(23, patch, stride), grid_positions(29, patch, stride), indexing="ij")
    gy, gx = gy.ravel(), gx.ravel()
    expected = [not kept[y : y + patch, x : x + patch].all() for y, x in zip(gy, gx)]
    free = free_patches(kept, gy, gx, patch)
    assert free.tolist() == expected and 0 < free.sum() < len(free)


def test_patches_inside_the_kept_texels_change_no_texel(monkeypatch):
    """Without the control term (lambda 0: the robust weights' scale cancels in the votes' means), leaving
    out the patches inside the sample gives the result of voting with every patch."""
    rng = np.random.default_rng(11)
    sample = rng.normal(size=(24, 24, 6)).astype(np.float32)
    target = rng.normal(size=(48, 48, 2)).astype(np.float32)
    valid = rng.random((48, 48, 2)) < 0.5
    params = TOParams(levels=(2, 1), iterations=(2, 2), refine_patches=(4,), lambda_=0.0, pca_dims=8)
    run = lambda: texture_optimization(sample, target, valid, (12, 10), 4, params, progress=False)[0]  # noqa: E731
    skipped = run()
    monkeypatch.setattr(synthesis.texture_optimization, "free_patches", lambda k, gy, gx, p: np.ones(len(gy), bool))
    np.testing.assert_allclose(skipped, run(), rtol=1e-5, atol=1e-5)


def test_a_sample_of_two_texels_at_the_coarsest_level_still_has_candidates(rng):
    """An 8x8 sample is 2x2 at level 1/4: a 2x2 neighbourhood would be its only candidate (a covariance of
    one patch: NaN, then a crash); the pass takes 1x1 neighbourhoods there (`--holdout 0.25` of a 24-texel
    sample keeps such an inside)."""
    sample = rng.normal(size=(8, 8, 6)).astype(np.float32)
    target = rng.normal(size=(24, 24, 2)).astype(np.float32)
    x, _ = texture_optimization(sample, target, np.ones((24, 24, 2), bool), (8, 8), 4, TOParams(), progress=False)
    assert np.isfinite(x).all()
    np.testing.assert_array_equal(x[8:16, 8:16], sample)


def test_the_band_beside_the_output_gives_the_numbers_of_the_band_first(tmp_path, small_sample, random10, monkeypatch):
    beside = _enlarge(small_sample, random10, tmp_path / "a.btf", seed=3)

    class AtOnce:
        """An executor that runs a job when it is submitted: the held-out border before the output."""

        def __init__(self, *args, **kwargs):
            pass

        def submit(self, fn, *args):
            done = Future()
            done.set_result(fn(*args))
            return done

        def shutdown(self, wait=True):
            pass

    monkeypatch.setattr(synthesis.enlarge, "ThreadPoolExecutor", AtOnce)
    first = _enlarge(small_sample, random10, tmp_path / "b.btf", seed=3)
    a, b = (np.asarray(CompressedBTF(tmp_path / f"{n}.btf").SV[:]) for n in "ab")
    np.testing.assert_array_equal(a, b)
    for key in ("estimated_abrdf_rmse", "round_changes", "blend", "notes"):
        assert beside[key] == first[key]


def test_fixed_seed_gives_identical_output_and_the_sample_is_kept(tmp_path, small_sample, random10, large_truth):
    runs = [_enlarge(small_sample, random10, tmp_path / f"r{i}.btf", seed=3, stages="full") for i in range(2)]
    a, b = (np.asarray(CompressedBTF(tmp_path / f"r{i}.btf").SV[:]) for i in range(2))
    np.testing.assert_array_equal(a, b)
    x, y = AT
    np.testing.assert_allclose(a[:, y : y + SMALL[0], x : x + SMALL[1]], np.asarray(small_sample.SV[:]), atol=1e-6)
    r = CompressedBTF(tmp_path / "r0.btf")
    np.testing.assert_array_equal(r.U, small_sample.U)
    assert r.attrs["sample_at"] == list(AT) and r.provenance["stages"] == "full"
    assert len(runs[0]["to_changes"]) == len(schedule(TOParams())) and runs[0]["peak_rss_mb"] > 0
    # rounds are kept only where the held-out border gains beyond its noise; none kept is said so
    rounds, notes = runs[0]["round_changes"], runs[0]["notes"]
    assert len(rounds) <= 3 and (len(rounds) > 0) != any("best without the blend" in n for n in notes)


@pytest.mark.parametrize("kind", ["random10", "mean"])
def test_after_the_blend_every_texel_meets_its_constraints(tmp_path, small_sample, large_truth, kind):
    cset = extract_constraints(large_truth, kind, seed=1, progress=False)
    run = _enlarge(
        small_sample,
        cset,
        tmp_path / "r.btf",
        stages="full",
        max_rounds=1,
        blend_noise=0.0,
        alpha=3.0,
        beta=1.0,
        blend_prior="sample",
        holdout=0.0,
    )
    # Ten directions make an ill-conditioned system, and the user is told; one mean image does not.
    assert any("ill-conditioned" in w for w in run["warnings"]) == (kind == "random10")
    r = CompressedBTF(tmp_path / "r.btf")
    model = ConstraintModel(r.U, r.view_dirs, r.light_dirs, r.eps, cset)
    targets, _ = model.targets(cset)
    z = np.asarray(r.SV[:]).transpose(1, 2, 0).reshape(-1, model.k)
    outside = np.ones(LARGE, bool)
    outside[AT[1] : AT[1] + SMALL[0], AT[0] : AT[0] + SMALL[1]] = False
    b = targets.reshape(-1, model.m)[outside.ravel()]
    residual = np.abs(model.evaluate(z[outside.ravel()]) - b).max(axis=1) / np.abs(b).max(axis=1)
    # Issue 14: texels the exact blend throws out of the sample's range are reset (never a non-finite BTF)
    print(f"{kind}: {run['texels_reset']} of {outside.sum()} texels reset")
    assert (residual >= RELATIVE_RESIDUAL).sum() <= run["texels_reset"]
    assert run["texels_reset"] == 0 or kind == "random10"  # one well-conditioned mean image: no texel leaves


def _decoded_is_finite(path):
    """Every radiance exp(U z) - eps of a written BTF is finite (all (view, light, channel) rows, all texels)."""
    r = CompressedBTF(path)
    rows = np.asarray(r.U, np.float64).reshape(-1, r.components)
    z = np.asarray(r.SV[:], np.float64).reshape(r.components, -1)
    with np.errstate(over="ignore"):
        return bool(np.isfinite(np.exp(rows @ z)).all())


def test_no_option_writes_non_finite_radiance(tmp_path, small_sample, random10, large_truth):
    # Photographs with 20% noise: meeting them exactly (the paper's blend, --blend-noise 0 --alpha 1) throws
    # texels far outside the sample's appearance; those are reset to the unconstrained mix, and said so.
    rng = np.random.default_rng(7)
    noisy = ConstraintSet(
        random10.size,
        [
            replace(c, image=(c.image * np.exp(rng.normal(0, PHOTO_NOISE, c.image.shape))).astype(np.float32))
            for c in random10.constraints
        ],
    )
    cases = {
        "exact": dict(blend_noise=0.0, alpha=1.0, beta=1.0, blend_prior="sample", holdout=0.0),
        "exact, held-out border": dict(blend_noise=0.0, alpha=1.0),
        "auto": {},
    }
    runs = {
        name: _enlarge(small_sample, noisy, tmp_path / f"{i}.btf", **options)
        for i, (name, options) in enumerate(cases.items())
    }
    exact, auto = runs["exact"], runs["auto"]
    assert exact["texels_reset"] > 0 and exact["texels_outside_sample"] == 0
    assert CompressedBTF(tmp_path / "0.btf").provenance["texels_reset"] == exact["texels_reset"]
    assert any("were reset" in w and "--blend-noise auto" in w for w in exact["warnings"])
    assert auto["texels_reset"] == 0 and auto["warnings"] == []
    e = {}
    for i, name in enumerate(cases):
        assert _decoded_is_finite(tmp_path / f"{i}.btf"), name
        e[name] = abrdf_rmse(CompressedBTF(tmp_path / f"{i}.btf"), large_truth, progress=False)["abrdf_rmse"]
    print("64x64 leather random10, 20% photo noise, ABRDF RMSE: " + ", ".join(f"{n} {v:.4f}" for n, v in e.items()))
    assert all(np.isfinite(v) for v in e.values()) and e["auto"] < e["exact"]


def test_the_self_estimate_is_reported_and_near_the_true_error(tmp_path, small_sample, random10, large_truth):
    r = _enlarge(small_sample, random10, tmp_path / "r.btf")
    true = abrdf_rmse(CompressedBTF(tmp_path / "r.btf"), large_truth, progress=False)["abrdf_rmse"]
    estimate = r["estimated_abrdf_rmse"]
    provenance = CompressedBTF(tmp_path / "r.btf").provenance
    assert provenance["estimated_abrdf_rmse"] == estimate == r["self_estimate"]["estimated_abrdf_rmse"]
    held = r["self_estimate"]["held_out_abrdf_rmse"]
    assert set(held) == {"to", "correction", "full"} if r["correction"] else {"to", "full"}
    assert held["full"] <= held.get("correction", held["to"]) <= held["to"]  # each step kept only where it gains
    rounds = r["blend"]["rounds"]
    assert all(0 < w["alpha"] <= 1 and w["alpha"] + w["beta"] == pytest.approx(1) for w in rounds)
    assert r["blend"]["noise"]["min"] > 0 and r["blend"]["noise_setting"] == "auto"
    print(f"64x64 leather random10: estimated ABRDF RMSE {estimate:.4f}, true {true:.4f}")
    assert abs(estimate - true) < SELF_ESTIMATE_TOLERANCE * true
    r0 = _enlarge(small_sample, random10, tmp_path / "n.btf", stages="to", holdout=0.0)
    assert r0["estimated_abrdf_rmse"] is None and r0["self_estimate"] is None
    with pytest.raises(InputError, match="measured on the held-out border"):
        _enlarge(small_sample, random10, tmp_path / "x", holdout=0.0)
    with pytest.raises(InputError, match="too small to hold out.*use a smaller --holdout, or --holdout 0"):
        _enlarge(small_sample, random10, tmp_path / "x", holdout=0.25, patch=40, halo=40)
    h = small_sample.height
    with pytest.raises(InputError, match=r"at least 4 texels\); use --holdout 0 \(no self-estimate\), or a smaller"):
        _enlarge(small_sample, random10, tmp_path / "x", holdout=0.01, patch=h - 7, halo=h)  # the narrowest border
    assert not (tmp_path / "x").exists()


def test_the_sample_s_own_error_is_its_compression_error_where_compress_measured_it(tmp_path, small_sample, random10):
    params = dict(stages="to")
    r = _enlarge(small_sample, random10, tmp_path / "r.btf", **params)["self_estimate"]
    assert r["sample_error_from"] == "compression"
    assert r["sample_abrdf_rmse"] == pytest.approx(float(np.mean(small_sample.compression_error[:], dtype=np.float64)))
    # the same sample without the map (made by another tool): the photographs' residuals stand in for it
    z = np.asarray(small_sample.SV[:])
    with BTFWriter(
        tmp_path / "bare.btf",
        small_sample.U,
        z.shape[1:],
        small_sample.view_dirs,
        small_sample.light_dirs,
        small_sample.eps,
    ) as w:
        w.SV[:] = z
    bare = _enlarge(CompressedBTF(tmp_path / "bare.btf"), random10, tmp_path / "b.btf", **params)["self_estimate"]
    assert bare["sample_error_from"] == "photographs"
    # texels beside the sample synthesize alike; only the sample's own term differs
    assert bare["held_out_abrdf_rmse"] == r["held_out_abrdf_rmse"]
    assert bare["sample_abrdf_rmse"] != r["sample_abrdf_rmse"]


def test_texels_outside_sample_counts_components_beyond_the_range():
    rng = np.random.default_rng(3)
    sample = rng.uniform(-1, 1, (8, 8, 4))
    sample[0, 0], sample[0, 1] = -1.0, 1.0
    z = rng.uniform(-1, 1, (5, 6, 4))
    z[1, 2, 3] = 3.5  # range [-1, 1], width 2: beyond 1 + 2
    z[4, 0, 0] = -2.9  # within -1 - 2
    z[0, 5, 1] = -3.2
    assert texels_outside_sample(z, sample) == 2


def test_quantiles_of_sorted_values_are_numpys_quantiles():
    values = np.random.default_rng(5).normal(size=(97, 131))
    values[3, :40] = 0.25  # ties
    expected = np.quantile(values.ravel(), np.linspace(0, 1, synthesis.statistical.QUANTILES))
    np.testing.assert_array_equal(synthesis.statistical._quantiles(values), expected)


def test_statistical_step_moves_statistics_towards_the_sample(small_sample, to_run):
    to = np.asarray(CompressedBTF(to_run[0]).SV[:]).transpose(1, 2, 0)
    stats = SampleStatistics(np.asarray(small_sample.SV[:]).transpose(1, 2, 0), PSParams(n_scales=3))
    after = impose_statistics(to, stats, progress=False)
    before_d, after_d = statistics_distance(to, stats), statistics_distance(after, stats)
    print(f"PS statistics distance {before_d:.4f} -> {after_d:.4f}")
    assert after_d < 0.8 * before_d


def test_to_beats_tiling_the_sample(tmp_path, small_sample, to_run, large_truth):
    e_to = abrdf_rmse(CompressedBTF(to_run[0]), large_truth, progress=False)["abrdf_rmse"]
    z = np.asarray(small_sample.SV[:]).transpose(1, 2, 0)
    with BTFWriter(
        tmp_path / "t.btf", small_sample.U, LARGE, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps
    ) as w:
        w.SV[:] = tile(z, LARGE, AT).transpose(2, 0, 1)
    e_tile = abrdf_rmse(CompressedBTF(tmp_path / "t.btf"), large_truth, progress=False)["abrdf_rmse"]
    print(f"64x64 leather random10: TO {e_to:.4f}, tile {e_tile:.4f}")
    assert e_to < e_tile


def test_refinement_with_smaller_neighbourhoods_fits_the_truth_better(
    tmp_path, small_sample, random10, large_truth, to_run
):
    assert EnlargeParams().refine_patches == (4, 2)  # the shared run is the refined one
    paper = tmp_path / "paper.btf"
    runs = {
        "paper": (paper, _enlarge(small_sample, random10, paper, stages="to", refine_patches=()), ()),
        "refined": (*to_run, (4, 2)),
    }
    errors = {}
    for name, (path, r, refine) in runs.items():
        assert len(r["to_changes"]) == 3 + len(refine)
        errors[name] = abrdf_rmse(CompressedBTF(path), large_truth, progress=False)["abrdf_rmse"]
    print(f"64x64 leather random10, TO: 8x8 only {errors['paper']:.4f}, then 4x4 and 2x2 {errors['refined']:.4f}")
    assert errors["refined"] < errors["paper"]
    for bad in ((8,), (2, 4), (1,)):
        with pytest.raises(InputError, match="--refine-patches must be decreasing"):
            _enlarge(small_sample, random10, tmp_path / "x", refine_patches=bad)
    assert not (tmp_path / "x").exists()


def test_bad_geometry_is_explained(tmp_path, small_sample, random10):
    with pytest.raises(InputError, match="smaller than the sample"):
        enlarge(small_sample, random10, tmp_path / "x", size=(16, 64), sample_at=(0, 0), progress=False)
    with pytest.raises(InputError, match="does not fit"):
        enlarge(small_sample, random10, tmp_path / "x", size=LARGE, sample_at=(40, 0), progress=False)
    with pytest.raises(InputError, match="on the output's grid"):
        enlarge(small_sample, random10, tmp_path / "x", size=(48, 48), sample_at=(0, 0), progress=False)
    with pytest.raises(InputError, match="choose one of to, to.ps, full"):
        _enlarge(small_sample, random10, tmp_path / "x", stages="all")
    assert not (tmp_path / "x").exists()


def test_numpy_kdtree_and_opencl_backends_agree(tmp_path, small_sample, random10):
    for backend in ("numpy", "kdtree", "opencl"):
        r = _enlarge(small_sample, random10, tmp_path / f"{backend}.btf", stages="to", backend=backend, seed=1)
        assert r["backend"].startswith(backend)
    a, b, c = (np.asarray(CompressedBTF(tmp_path / f"{n}.btf").SV[:]) for n in ("numpy", "kdtree", "opencl"))
    # Identical neighbour choices give identical votes; float32 sums may differ in the last bits.
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(a, c, rtol=1e-4, atol=1e-4)


def test_select_final_vote_copies_sample_texels(tmp_path, small_sample, random10):
    """With the discrete last M-step every texel is one of the sample's eigen-texture vectors."""
    _enlarge(small_sample, random10, tmp_path / "s.btf", stages="to", final_vote="select")
    out = np.asarray(CompressedBTF(tmp_path / "s.btf").SV[:]).reshape(small_sample.components, -1).T
    sample = np.asarray(small_sample.SV[:]).reshape(small_sample.components, -1).T
    dist = ((out[:, None, :] - sample[None]) ** 2).sum(-1).min(axis=1)
    assert dist.max() < 1e-8
    with pytest.raises(InputError, match="mean, select"):
        _enlarge(small_sample, random10, tmp_path / "x", final_vote="median")


@pytest.mark.parametrize("corner_bound", [0.5 * MAX_LOG_RADIANCE, 0.5 * (MAX_LOG_RADIANCE + FLOAT32_LOG_LIMIT)])
def test_the_finite_box_holds_a_sample_whose_range_corners_exceed_the_limit_but_whose_texels_do_not(corner_bound):
    # 64 texels, each extreme in one component only (radiance exp(+-c)); the box's corners reach exp(64 c)
    k = 64
    c = corner_bound / k
    U = np.ones((1, 1, 1, k))
    z = np.concatenate([c * np.eye(k), -c * np.eye(k)]).reshape(2, k, k)
    low, high = finite_box(U, z)
    assert np.all(low <= -c) and np.all(high >= c)  # the sample's own texels are inside it
    assert np.abs(U.reshape(-1, k)).sum() * np.maximum(np.abs(low), np.abs(high)).max() <= FLOAT32_LOG_LIMIT


def test_the_finite_box_refuses_a_damaged_sample_and_one_too_wide_for_float32():
    k = 64
    c = 1.5 * FLOAT32_LOG_LIMIT / k
    U = np.ones((1, 1, 1, k))
    spread = np.concatenate([c * np.eye(k), -c * np.eye(k)])
    with pytest.raises(InputError, match="beyond float32 .* compress the sample with fewer components"):
        finite_box(U, spread)
    with pytest.raises(InputError, match="its eigen-textures are damaged"):
        finite_box(U, np.concatenate([spread, np.full((1, k), c)]))


def test_the_sharpness_rule_measures_the_blur_against_the_photographs(small_sample, random10, rng):
    """`_photo_blur` of a step (the model's values before it, eigen-textures after it), against photographs
    that are the model's values of a sharp texture: 0 before, more after a 3 x 3 box blur of it or after
    noise on it; a texel whose photograph row is not valid takes the before value."""
    from scipy.ndimage import uniform_filter

    from synthesis.correction import model_values
    from synthesis.enlarge import _photo_blur

    model = ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, random10)
    z = np.asarray(small_sample.SV[:], np.float32).transpose(1, 2, 0)
    x = np.concatenate([z, z[::-1], z[:, ::-1]], axis=0)[:, : z.shape[1]].copy()
    valid = np.ones(x.shape[:2] + (model.m,), bool)
    valid[:3] = False
    problem = type("P", (), {"texels": None, "targets": model_values(model, x), "valid": valid, "name": ""})()
    blurred = uniform_filter(x, size=(3, 3, 1), mode="mirror").astype(np.float32)
    noisy = (x + 0.05 * x.std(axis=(0, 1)) * rng.normal(size=x.shape)).astype(np.float32)
    sharp, blurry = model_values(model, x), model_values(model, blurred)
    assert _photo_blur(problem, model, sharp, x.copy()) == (0.0, 0.0)
    before, after = _photo_blur(problem, model, sharp, blurred)
    assert before == 0.0 < after
    assert _photo_blur(problem, model, blurry, x)[1] < _photo_blur(problem, model, blurry, x)[0]
    assert _photo_blur(problem, model, sharp, noisy)[1] > 0.0


def test_a_correction_refused_by_the_sharpness_rule_leaves_texture_optimizations_result(
    tmp_path, small_sample, random10, to_run, monkeypatch
):
    """Where the rule refuses the correction (forced here: this material's correction passes it), `full` is
    Texture Optimization's result bit for bit, with its self-estimate, no correction and no round, and says
    so; in tiles likewise, counted per tile."""
    r = _enlarge(small_sample, random10, tmp_path / "kept.btf")
    blur = r["sharpness"]["photo_blur_before_after"]
    assert r["correction"] is not None and blur[1] <= blur[0] and not r["sharpness"]["refused"]
    calls = iter(range(10**6))
    monkeypatch.setattr(synthesis.enlarge, "spectrum_distance", lambda images, reference: float(next(calls) % 2))
    for side in (0, LARGE[0] // 2):
        out = tmp_path / f"refused-{side}.btf"
        r = _enlarge(small_sample, random10, out, tile=side, halo=8)
        assert r["sharpness"]["refused"] and r["correction"] is None and r["round_changes"] == []
        assert any("was not applied" in n and "sharpness rule" in n for n in r["notes"]), r["notes"]
        assert CompressedBTF(out).provenance["sharpness"] == r["sharpness"]
        if side == 0:
            to_path, to_result = to_run
            np.testing.assert_array_equal(
                np.asarray(CompressedBTF(out).SV[:]), np.asarray(CompressedBTF(to_path).SV[:])
            )
            assert r["estimated_abrdf_rmse"] == to_result["estimated_abrdf_rmse"]
        else:
            assert "in 4 of 4 tiles" in " ".join(r["notes"])


def test_the_border_weighs_the_two_corrections_by_their_cross_fitted_error(
    tmp_path, small_sample, random10, monkeypatch
):
    """The correction is w linear + (1 - w) nearest-neighbour, w chosen on the border: its cross-fitted
    border error is at most that of either alone (forced by LINEAR_WEIGHTS (1,) and (0,), on the same
    Texture Optimization result), and the record names the weight chosen. On this material (random10) the
    combination 0.75 linear gains 3% on the linear correction alone, the nearest-neighbour one loses 13%."""
    from synthesis.correction import LINEAR_WEIGHTS

    held, records = {}, {}
    for name, weights in (("linear", (1.0,)), ("neighbours", (0.0,)), ("combined", LINEAR_WEIGHTS)):
        monkeypatch.setattr(synthesis.enlarge, "LINEAR_WEIGHTS", weights)
        r = _enlarge(small_sample, random10, tmp_path / f"{name}.btf")
        held[name], records[name] = r["self_estimate"]["held_out_abrdf_rmse"], r["correction"]
    print({n: (h["correction"], records[n]) for n, h in held.items()})
    assert held["linear"]["to"] == held["neighbours"]["to"] == held["combined"]["to"]
    assert records["linear"]["kind"] == "linear" and records["neighbours"]["kind"] == "neighbours"
    assert held["combined"]["correction"] < min(held["linear"]["correction"], held["neighbours"]["correction"])
    record = records["combined"]
    assert record["kind"] == "combined" and 0 < record["linear_weight"] < 1
    assert record["linear_weight"] in LINEAR_WEIGHTS
    assert CompressedBTF(tmp_path / "combined.btf").provenance["correction"] == record
