"""Routing: J_j from the crossings, P = J_j (J_j^T J_j)^-1, positive null vector N, rank check."""
import numpy as np
import pytest

from tendonlab.errors import PresetError
from tendonlab.model.routing import Routing, routing_matrix
from tendonlab.presets import list_presets, load_preset

PRESETS = list_presets()
R = 0.02  # [m]


@pytest.mark.parametrize("path", PRESETS, ids=[p.stem for p in PRESETS])
def test_routing_identities_for_each_preset(path):
    preset = load_preset(path)
    r = Routing(preset)
    n, m = preset.n, preset.m
    assert r.J_j.shape == (m, n) and r.P.shape == (m, n)
    np.testing.assert_allclose(r.J_j.T @ r.P, np.eye(n), atol=1e-12)
    assert r.N is not None, "every shipped preset has a positive null vector (pretension)"
    assert r.N.shape == (m,)
    assert np.all(r.N > 0) and r.N.max() == pytest.approx(1.0)
    np.testing.assert_allclose(r.J_j.T @ r.N, 0.0, atol=1e-14)
    # the preset's cached routing is the same
    np.testing.assert_array_equal(preset.routing.J_j, r.J_j)
    assert not r.J_j.flags.writeable and not r.P.flags.writeable and not r.N.flags.writeable


EXPECTED_J = {
    "one_link": R * np.array([[1.0], [-1.0]]),
    "two_link": R * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]]),
    "two_link_sec9": R * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]]),
    "two_link_stiffening": R * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]]),
    "two_link_p2p": R * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]]),
    "three_link": R * np.array([[1, 0, 0], [-1, 1, 0], [0, -1, 1], [0, 0, -1]], dtype=float),
}


@pytest.mark.parametrize("name", sorted(EXPECTED_J))
def test_routing_matrix_of_presets(name):
    r = load_preset(name).routing
    np.testing.assert_allclose(r.J_j, EXPECTED_J[name], rtol=0, atol=0)
    np.testing.assert_allclose(r.N, np.ones(r.m), atol=1e-12)   # n+1 chains: N = (1, ..., 1)


def test_P_formula():
    J = EXPECTED_J["two_link"]
    r = Routing.from_matrix(J)
    np.testing.assert_allclose(r.P, J @ np.linalg.inv(J.T @ J), rtol=1e-13)


def test_rank_deficient_raises_preset_error():
    J = R * np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])   # nobody crosses the elbow
    with pytest.raises(PresetError) as ei:
        Routing.from_matrix(J, file="rig.toml")
    e = ei.value
    assert e.key == "tendons" and e.file == "rig.toml"
    assert "rank 1 < n = 2" in str(e)
    assert str(J.tolist()) in str(e)                            # the offending matrix is shown


def test_too_few_tendons_raises():
    with pytest.raises(PresetError, match="rank 1 < n = 2"):
        Routing.from_matrix(R * np.array([[1.0, 1.0]]))


def test_square_routing_has_no_null_vector():
    r = Routing.from_matrix(R * np.array([[1.0, 0.0], [-1.0, 1.0]]))
    assert r.N is None
    np.testing.assert_allclose(r.J_j.T @ r.P, np.eye(2), atol=1e-12)


def test_no_positive_null_vector():
    # J_j^T N = 0 only for N ~ (1, 1, -1): the tendons cannot all be pretensioned
    r = Routing.from_matrix(R * np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    assert r.N is None


def test_null_space_of_dimension_two():
    # two antagonistic pairs on two joints: N = (1, 1, 1, 1) from the projection of ones
    r = Routing.from_matrix(R * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]))
    np.testing.assert_allclose(r.N, np.ones(4), atol=1e-12)
    # a case where the projection of ones is not positive but a positive N exists (LP path)
    J = np.array([[3.0, -3.0], [1.0, 2.0], [2.0, 0.0], [-1.0, -1.0]])
    r = Routing.from_matrix(J)
    assert r.N is not None and np.all(r.N > 0) and r.N.max() == pytest.approx(1.0)
    np.testing.assert_allclose(J.T @ r.N, 0.0, atol=1e-12)


def test_routing_matrix_from_tendons():
    preset = load_preset("two_link")
    np.testing.assert_array_equal(routing_matrix(preset.joints, preset.tendons), EXPECTED_J["two_link"])
