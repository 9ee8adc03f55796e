import json
import re

import numpy as np
import pytest

from btfcore.directions import from_theta_phi
from btfcore.errors import DataError, FormatError, InputError
from btfcore.images import read_exr, write_exr
from synthesis.constraint_model import ConstraintModel
from synthesis.constraints import (
    Constraint,
    ConstraintSet,
    extract_constraints,
    read_constraint_set,
    write_constraint_set,
)

#: Central-difference step and agreement of the analytic Jacobian with it.
JACOBIAN_STEP, JACOBIAN_ATOL = 1e-6, 1e-7


def test_extracted_sets_round_trip_through_the_folder_format(tmp_path, large_truth):
    top = extract_constraints(large_truth, "top", progress=False)
    assert len(top) == 1 and top.constraints[0].view[2] == pytest.approx(1.0)
    np.testing.assert_array_equal(top.constraints[0].image, large_truth.image(0, 0))
    rand = extract_constraints(large_truth, "random10", seed=4, progress=False)
    pairs = {(tuple(c.view), tuple(c.light)) for c in rand.constraints}
    assert len(rand) == 10 and len(pairs) == 10
    assert (
        extract_constraints(large_truth, "random10", seed=4, progress=False).constraints[5].light.tolist()
        == rand.constraints[5].light.tolist()
    )
    mean = extract_constraints(large_truth, "mean", progress=False)
    expected = np.mean([large_truth.image(0, l) for l in range(large_truth.n_lights)], axis=0)
    np.testing.assert_allclose(mean.constraints[0].image, expected, rtol=1e-5)
    write_constraint_set(tmp_path / "c", rand)
    back = read_constraint_set(tmp_path / "c")
    assert back.size == rand.size and [c.kind for c in back.constraints] == ["direction"] * 10
    np.testing.assert_array_equal(back.constraints[3].image, rand.constraints[3].image)
    np.testing.assert_allclose(back.constraints[3].light, rand.constraints[3].light)


def test_a_generator_of_constraints_is_written_one_at_a_time(tmp_path, rng):
    """The writer stores each constraint before it takes the next, and writes the provenance last."""
    taken = []

    def constraints():
        for i in range(3):
            if taken:  # the previous constraint's image is on disk (in the hidden temporary folder) already
                assert len(list(tmp_path.glob(f".c.partial*/c{len(taken) - 1:02d}.exr"))) == 1
            image = rng.uniform(0.0, 1.0, (8, 12, 3)).astype(np.float32)
            taken.append({"i": i, "mean": float(image.mean())})
            yield Constraint("direction", from_theta_phi(10.0 * i, 0.0), image, from_theta_phi(0.0, 0.0))

    write_constraint_set(tmp_path / "c", ConstraintSet((8, 12), constraints(), {"photos": taken}))
    back = read_constraint_set(tmp_path / "c")
    assert len(back) == 3 and back.provenance["photos"] == taken
    assert [float(c.image.mean()) for c in back.constraints] == pytest.approx([t["mean"] for t in taken])


def test_bad_constraint_folders(tmp_path, large_truth):
    write_constraint_set(tmp_path / "c", extract_constraints(large_truth, "top", progress=False))
    meta = json.loads((tmp_path / "c" / "constraints.json").read_text())
    for view in ("up", [0, 0, "z"], [0, 0, 1, 0]):
        bad = json.loads(json.dumps(meta))
        bad["constraints"][0]["view"] = view
        (tmp_path / "c" / "constraints.json").write_text(json.dumps(bad))
        with pytest.raises(FormatError, match="must be a unit vector"):
            read_constraint_set(tmp_path / "c")
    image = tmp_path / "c" / meta["constraints"][0]["image"]
    (tmp_path / "c" / "constraints.json").write_text(json.dumps(meta))
    pixels = read_exr(image)
    pixels[0, 0, 0] = np.nan
    write_exr(image, pixels, overwrite=True)
    with pytest.raises(DataError, match=f"^{re.escape(str(image))}: 1 values are NaN"):  # the image with its folder
        read_constraint_set(tmp_path / "c")
    meta["size"] = [32, 64]
    (tmp_path / "c" / "constraints.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=f"^{re.escape(str(image))} is .* on the set's grid"):
        read_constraint_set(tmp_path / "c")
    meta["constraints"][0]["kind"] = "sideways"
    (tmp_path / "c" / "constraints.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="kind 'sideways'"):
        read_constraint_set(tmp_path / "c")
    meta["constraints"][0].update(kind="direction", image="../escape.exr")
    (tmp_path / "c" / "constraints.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="not a file in"):
        read_constraint_set(tmp_path / "c")
    with pytest.raises(InputError, match="no constraints.json"):
        read_constraint_set(tmp_path)


def test_model_of_sampled_directions_is_the_btf_itself(small_sample, large_truth):
    cset = extract_constraints(large_truth, "random10", seed=1, progress=False)
    model = ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, cset)
    z = np.asarray(small_sample.SV[:, 3, 5], np.float64)
    for i, c in enumerate(cset.constraints):
        v = int(np.argmax(small_sample.view_dirs @ c.view))
        l = int(np.argmax(small_sample.light_dirs @ c.light))
        expected = np.log(small_sample.abrdf(3, 5)[v, l] + small_sample.eps)
        np.testing.assert_allclose(model.evaluate(z[None])[0, 3 * i : 3 * i + 3], expected, rtol=1e-5, atol=1e-5)


def test_mean_model_and_its_jacobian(small_sample, large_truth, rng):
    cset = extract_constraints(large_truth, "mean", progress=False)
    model = ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, cset)
    assert not model.is_linear
    z = np.asarray(small_sample.SV[:, 7, 2], np.float64)
    expected = np.log(small_sample.abrdf(7, 2)[0].astype(np.float64).mean(axis=0) + small_sample.eps)
    np.testing.assert_allclose(model.evaluate(z[None])[0], expected, rtol=1e-5)
    zs = z + rng.normal(scale=0.1, size=(4, len(z)))
    J = model.jacobian(zs)
    for j in rng.choice(len(z), 5, replace=False):
        step = np.zeros(len(z))
        step[j] = JACOBIAN_STEP
        numeric = (model.evaluate(zs + step) - model.evaluate(zs - step)) / (2 * JACOBIAN_STEP)
        np.testing.assert_allclose(J[:, :, j], numeric, atol=JACOBIAN_ATOL)


def test_uncovered_directions_are_named(small_sample):
    image = np.ones((64, 64, 3), np.float32)
    cset = ConstraintSet((64, 64), [Constraint("direction", from_theta_phi(0, 0), image, from_theta_phi(70, 10))])
    with pytest.raises(InputError, match=r"does not cover constraint 0 \(direction view 0.0,0.0 light 70.0,10.0\)"):
        ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, cset)
    both = ConstraintSet((64, 64), [Constraint("direction", from_theta_phi(75, 0), image, from_theta_phi(70, 10))])
    with pytest.raises(InputError) as e:
        ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, both)
    assert str(e.value).count("constraint 0") == 1 and "): its view and light" in str(e.value), str(e.value)
    inside = ConstraintSet((64, 64), [Constraint("direction", from_theta_phi(15, 40), image, from_theta_phi(20, 0))])
    model = ConstraintModel(small_sample.U, small_sample.view_dirs, small_sample.light_dirs, small_sample.eps, inside)
    assert model.m == 3
