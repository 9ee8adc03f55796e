import numpy as np
import pytest

from btfcore.directions import (
    DOME1_RINGS,
    Sampling,
    dome1_geometry,
    from_theta_phi,
    parse_theta_phi,
    sampling,
    to_theta_phi,
)
from btfcore.errors import InputError

ANGLE_TOLERANCE_DEG = 1e-9
WEIGHT_TOLERANCE = 1e-9


def test_dome1_has_151_unit_directions_in_the_documented_rings():
    d = sampling("dome1").directions
    assert d.shape == (151, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.all(d[:, 2] > 0)
    theta, phi = to_theta_phi(d)
    counts = [int(np.sum(np.isclose(theta, t))) for t, _, _ in DOME1_RINGS]
    assert counts == [1, 6, 12, 12, 12, 18, 18, 24, 24, 24]
    for t, n, offset in DOME1_RINGS:
        ring = np.sort(phi[np.isclose(theta, t)])
        expected = np.sort((offset + 360.0 * np.arange(n) / n) % 360.0)
        np.testing.assert_allclose(ring, expected, atol=1e-9)


def test_reduced_samplings_are_the_documented_subsets():
    full = sampling("dome1").directions
    for name, rings in {"dome1-13": {0.0: 1, 30.0: 12}, "dome1-25": {0.0: 1, 30.0: 12, 60.0: 12}}.items():
        d = sampling(name).directions
        assert len(d) == sum(rings.values())
        assert np.all(np.max(d @ full.T, axis=1) > 1 - 1e-12), "every direction is one of Dome I's"
        theta, phi = to_theta_phi(d)
        for t, n in rings.items():
            assert np.sum(np.isclose(theta, t)) == n
    _, phi60 = to_theta_phi(sampling("dome1-25").directions[13:])
    np.testing.assert_allclose(np.sort(phi60), np.arange(0, 360, 30), atol=1e-9)


def test_unknown_sampling_lists_the_valid_names():
    with pytest.raises(InputError, match="dome1-13"):
        sampling("dome2")


def test_theta_phi_round_trip(rng):
    theta = rng.uniform(0, 90, 200)
    phi = rng.uniform(0, 360, 200)
    t2, p2 = to_theta_phi(from_theta_phi(theta, phi))
    np.testing.assert_allclose(t2, theta, atol=ANGLE_TOLERANCE_DEG)
    np.testing.assert_allclose(p2, phi, atol=1e-7)
    assert to_theta_phi([0.0, 0.0, 1.0]) == (0.0, 0.0)
    np.testing.assert_allclose(from_theta_phi(90, 90), [0, 1, 0], atol=1e-15)


def test_nearest_finds_each_direction_after_a_small_perturbation(rng):
    s = sampling("dome1")
    noisy = s.directions + rng.normal(scale=0.01, size=s.directions.shape)
    assert np.array_equal(s.nearest(noisy), np.arange(151))


def test_interpolation_weights_are_one_hot_at_samples_and_linear_inside():
    s = sampling("dome1-25")
    idx, w = s.interpolation_weights(s.directions)
    assert np.allclose(w.max(axis=1), 1.0, atol=WEIGHT_TOLERANCE)
    assert np.array_equal(idx[np.arange(25), np.argmax(w, axis=1)], np.arange(25))

    theta = np.linspace(1, 55, 40)  # inside the hull of the 60-degree chords
    q = from_theta_phi(theta, np.linspace(0, 350, 40))
    idx, w = s.interpolation_weights(q)
    assert np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)
    # Barycentric weights reproduce any affine function of the disk coordinates.
    disk = lambda d: np.column_stack(
        [
            to_theta_phi(d)[0] / 90 * np.cos(np.radians(to_theta_phi(d)[1])),
            to_theta_phi(d)[0] / 90 * np.sin(np.radians(to_theta_phi(d)[1])),
        ]
    )
    f = disk(s.directions) @ [2.0, -3.0] + 0.5
    np.testing.assert_allclose(np.sum(w * f[idx], axis=1), disk(q) @ [2.0, -3.0] + 0.5, atol=1e-9)


def test_interpolation_outside_the_sampling_uses_the_nearest_edge():
    s = sampling("dome1-13")
    idx, w = s.interpolation_weights(from_theta_phi(70.0, 15.0))
    assert w[np.argmax(w)] == pytest.approx(1.0)
    assert idx[np.argmax(w)] == s.nearest(from_theta_phi(30.0, 15.0))
    idx, w = s.interpolation_weights(from_theta_phi(80.0, 30.0))
    used = sorted(idx[w > 0])
    assert len(used) == 2 and w[w > 0] == pytest.approx([0.5, 0.5])
    _, phis = to_theta_phi(s.directions[used])
    np.testing.assert_allclose(sorted(phis), [15.0, 45.0])


def test_a_sampling_rejects_non_unit_vectors():
    with pytest.raises(ValueError):
        Sampling("bad", np.array([[0.0, 0.0, 2.0]]))


def test_parse_theta_phi():
    np.testing.assert_allclose(parse_theta_phi("90,0"), [1, 0, 0], atol=1e-15)
    for bad in ("45", "a,b", "100,0", "-1,3"):
        with pytest.raises(InputError):
            parse_theta_phi(bad)


def test_dome1_geometry_puts_cameras_and_lights_on_the_hemisphere():
    g = dome1_geometry(0.5)
    np.testing.assert_allclose(np.linalg.norm(g.camera_positions, axis=1), 0.5)
    np.testing.assert_allclose(g.light_positions, g.camera_positions)


#: weights_at and interpolation_weights compute the same barycentric weights by different float paths.
WEIGHTS_AT_ATOL = 1e-9


@pytest.mark.parametrize("name", ["dome1", "dome1-13"])
def test_weights_at_matches_interpolation_weights(rng, name):
    s = sampling(name)
    theta, phi = rng.uniform(0, 89, 300), rng.uniform(0, 360, 300)
    queries = np.concatenate([from_theta_phi(theta, phi), s.directions[:5]])
    values = rng.normal(size=len(s))  # a function on the sampling, interpolated both ways
    idx, w = s.interpolation_weights(queries)
    for q, i, wi in zip(queries, idx, w):
        i1, w1 = s.weights_at(q)
        assert abs(float(w1 @ values[i1]) - float(wi @ values[i])) <= WEIGHTS_AT_ATOL
        assert abs(float(w1.sum()) - 1.0) <= WEIGHTS_AT_ATOL
