"""tendonlab.model.arm: Pinocchio arm from a URDF, regressor Y phi_r, payload, locking, errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from tendonlab.errors import ModelError
from tendonlab.model.arm import Arm, ChainArrays

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def _inertial(mass, com, inertia):
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return (
        f'<inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial>'
    )


def chain_urdf(n, *, axes=None, prismatic=(), branch=False, ee_mass=None, tip_xyz=(0.22, 0.01, -0.005)):
    """n-link serial chain with non-trivial joint origins, off-diagonal inertias, a rotor joint on
    the base and one on link1 (both continuous, to be locked) and a fixed "ee" link at the tip."""
    axes = axes or ["0 1 0", "0 0 1", "0.6 0 0.8", "1 0 0"][:n]
    out = ['<?xml version="1.0"?>', '<robot name="chain">', "<link name=\"base\"/>"]
    for i in range(n):
        out.append(
            f'<link name="link{i + 1}">'
            + _inertial(1.0 - 0.2 * i, (0.1 + 0.02 * i, 0.01, -0.02), (0.004, 0.02, 0.021, 0.001, -0.0005, 0.0002))
            + "</link>"
        )
        parent = "base" if i == 0 or (branch and i == n - 1) else f"link{i}"
        xyz = "0 0 0.5" if i == 0 else f"0.3 {0.02 * i} {-0.01 * i}"
        rpy = f"{0.1 * i} {-0.2 + 0.1 * i} {0.3 * i}"
        kind = "prismatic" if i in prismatic else "revolute"
        out.append(
            f'<joint name="j{i + 1}" type="{kind}"><parent link="{parent}"/><child link="link{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axes[i]}"/>'
            f'<limit lower="-3" upper="3" effort="10" velocity="10"/><dynamics damping="{0.03 + 0.01 * i}"/></joint>'
        )
    out.append('<link name="rotor_a_link">' + _inertial(0.01, (0, 0, 0), (1e-6, 1e-6, 1e-6, 0, 0, 0)) + "</link>")
    out.append(
        '<joint name="rotor_a" type="continuous"><parent link="base"/><child link="rotor_a_link"/>'
        '<origin xyz="-0.2 0 0.1"/><axis xyz="0 1 0"/></joint>'
    )
    out.append('<link name="rotor_b_link">' + _inertial(0.02, (0.01, 0, 0), (1e-6, 2e-6, 1e-6, 0, 0, 0)) + "</link>")
    out.append(
        '<joint name="rotor_b" type="continuous"><parent link="link1"/><child link="rotor_b_link"/>'
        '<origin xyz="0.05 0.03 0"/><axis xyz="0 1 0"/></joint>'
    )
    ee_inertial = "" if ee_mass is None else _inertial(ee_mass, (0, 0, 0), (0, 0, 0, 0, 0, 0))
    out.append(f'<link name="ee">{ee_inertial}</link>')
    out.append(
        f'<joint name="ee_joint" type="fixed"><parent link="link{n}"/><child link="ee"/>'
        f'<origin xyz="{tip_xyz[0]} {tip_xyz[1]} {tip_xyz[2]}"/></joint>'
    )
    out.append("</robot>")
    return "\n".join(out)


def write(tmp_path, text, name="chain.urdf"):
    path = tmp_path / name
    path.write_text(text)
    return path


def joint_names(n):
    return [f"j{i + 1}" for i in range(n)]


def random_states(n, k, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (k, n)), rng.uniform(-3, 3, (k, n)), rng.uniform(-5, 5, (k, n))


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("payload", [0.0, 0.35])
def test_regressor_times_phi_r_equals_rnea(tmp_path, n, payload):
    arm = Arm(write(tmp_path, chain_urdf(n)), joint_names(n), payload_mass=payload)
    Q, V, A = random_states(n, 25, seed=n)
    for q, v, a in zip(Q, V, A):
        Y = arm.regressor(q, v, a)
        assert Y.shape == (n, 11 * n)
        for nominal in (False, True):
            tau = arm.rnea(q, v, a, nominal=nominal)
            np.testing.assert_allclose(Y @ arm.phi_r(nominal=nominal), tau, rtol=0, atol=1e-12 * (1 + np.abs(tau).max()))
        # rnea includes F_d v
        tau_pin = pin.rnea(arm.model, arm.model.createData(), q, v, a)
        np.testing.assert_allclose(arm.rnea(q, v, a) - tau_pin, arm.damping * v, atol=1e-13)
    Ys = arm.regressor_many(Q, V, A)
    assert Ys.shape == (25, n, 11 * n)
    np.testing.assert_array_equal(Ys[3], arm.regressor(Q[3], V[3], A[3]))


def test_phi_r_layout_and_damping(tmp_path):
    arm = Arm(write(tmp_path, chain_urdf(2)), joint_names(2))
    phi = arm.phi_r()
    assert phi.shape == (22,)
    np.testing.assert_allclose(arm.damping, [0.03, 0.04])
    np.testing.assert_allclose(phi[20:], arm.damping)
    np.testing.assert_allclose(phi[:10], arm.model.inertias[1].toDynamicParameters())
    # link 1 carries the locked rotor_b (0.02 kg) attached to it; rotor_a is on the base
    assert phi[0] == pytest.approx(1.0 + 0.02)
    assert phi[10] == pytest.approx(0.8)


def test_payload_changes_true_phi_r_only(tmp_path):
    n, mp = 3, 0.4
    path = write(tmp_path, chain_urdf(n))
    bare = Arm(path, joint_names(n))
    arm = Arm(path, joint_names(n), payload_mass=mp)
    np.testing.assert_array_equal(arm.phi_r(nominal=True), bare.phi_r())
    np.testing.assert_array_equal(arm.phi_r(nominal=True), bare.phi_r(nominal=True))
    diff = arm.phi_r() - arm.phi_r(nominal=True)
    assert np.all(diff[: 10 * (n - 1)] == 0.0) and np.all(diff[10 * n :] == 0.0)
    assert diff[10 * (n - 1)] == pytest.approx(mp)
    # independent check: the same point mass written into the URDF's "ee" link
    ref = Arm(write(tmp_path, chain_urdf(n, ee_mass=mp), "ref.urdf"), joint_names(n))
    np.testing.assert_allclose(arm.phi_r(), ref.phi_r(), rtol=0, atol=1e-14)
    assert arm.ee_frame == "ee"
    # the regressor is shared; the true inverse dynamics follows phi_r(true)
    Q, V, A = random_states(n, 10, seed=7)
    for q, v, a in zip(Q, V, A):
        Y = arm.regressor(q, v, a)
        np.testing.assert_array_equal(Y, bare.regressor(q, v, a))
        tau = arm.rnea(q, v, a)
        np.testing.assert_allclose(Y @ arm.phi_r(), tau, atol=1e-12 * (1 + np.abs(tau).max()))
        np.testing.assert_allclose(tau, ref.rnea(q, v, a), atol=1e-12 * (1 + np.abs(tau).max()))
    with pytest.raises(ModelError):
        Arm(path, joint_names(n), payload_mass=-1.0)


def test_ee_frame_fallback_without_ee_link(tmp_path):
    text = chain_urdf(2).replace('name="ee"', 'name="tool"').replace('link="ee"', 'link="tool"')
    arm = Arm(write(tmp_path, text), joint_names(2), payload_mass=0.1)
    assert arm.ee_frame == "tool"
    frame = arm.model.frames[arm.model.getFrameId(arm.ee_frame)]
    np.testing.assert_allclose(frame.placement.translation, [0.22, 0.01, -0.005])


def test_locked_rotor_joints_are_gone(tmp_path):
    arm = Arm(write(tmp_path, chain_urdf(2)), joint_names(2))
    assert arm.full_model.nq == 2 + 2 * 2  # two continuous rotors (nq = 2 each)
    assert arm.model.nq == arm.model.nv == 2 and arm.nominal_model.nq == 2
    assert list(arm.model.names)[1:] == ["j1", "j2"]
    assert arm.n == 2 and arm.joint_names == ("j1", "j2")
    places = arm.frame_placements(np.zeros(2))
    assert {"ee", "rotor_a_link", "rotor_b_link", "link1", "link2"} <= set(places)


@pytest.mark.parametrize(
    "text, names, match",
    [
        (chain_urdf(3, prismatic=(1,)), joint_names(3), "revolute"),
        (chain_urdf(3, branch=True), joint_names(3), "serial chain"),
        (chain_urdf(2), ["j1", "nope"], "not found"),
        (chain_urdf(2), ["j2", "j1"], "base to tip"),
        (chain_urdf(2), ["j1", "rotor_a"], "revolute"),
        (chain_urdf(2), ["j1", "j1"], "repeat"),
        ("<robot name='x'><link name='a'/><oops", ["j1"], "Pinocchio"),
    ],
)
def test_bad_models_raise_model_error(tmp_path, text, names, match):
    with pytest.raises(ModelError, match=match):
        Arm(write(tmp_path, text), names)


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        Arm(tmp_path / "none.urdf", ["j1"])


def test_reference_dynamics_consistency(tmp_path):
    n = 3
    arm = Arm(write(tmp_path, chain_urdf(n)), joint_names(n), payload_mass=0.2)
    Q, V, A = random_states(n, 5, seed=3)
    for q, v, a in zip(Q, V, A):
        M = arm.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        C = arm.coriolis_matrix(q, v)
        G = arm.gravity_torque(q)
        tau = arm.rnea(q, v, a)
        np.testing.assert_allclose(M @ a + C @ v + G + arm.damping * v, tau, atol=1e-12 * (1 + abs(tau).max()))
        np.testing.assert_allclose(arm.aba(q, v, tau), a, rtol=1e-10, atol=1e-10)
        assert arm.kinetic_energy(q, v) == pytest.approx(0.5 * v @ M @ v, rel=1e-12)
        # Mdot - 2C is skew: check v^T (Mdot - 2C) v = 0 with a finite-difference Mdot
        h = 1e-6
        Mdot = (arm.mass_matrix(q + h * v) - arm.mass_matrix(q - h * v)) / (2 * h)
        S = Mdot - 2 * C
        np.testing.assert_allclose(S + S.T, 0, atol=1e-7)
        # G = dU/dq
        dU = [(arm.potential_energy(q + h * e) - arm.potential_energy(q - h * e)) / (2 * h) for e in np.eye(n)]
        np.testing.assert_allclose(dU, G, atol=1e-7)


def test_chain_arrays(tmp_path):
    arm = Arm(write(tmp_path, chain_urdf(3)), joint_names(3), payload_mass=0.1)
    ch = arm.chain()
    assert isinstance(ch, ChainArrays)
    shapes = dict(rot=(3, 3, 3), trans=(3, 3), axis=(3, 3), mass=(3,), com=(3, 3), inertia=(3, 3, 3),
                  gravity=(3,), damping=(3,), work_vec=(3, 12, 3), work_mat=(3, 5))
    for name, shape in shapes.items():
        a = getattr(ch, name)
        assert a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous, name
    np.testing.assert_allclose(np.linalg.norm(ch.axis, axis=1), 1.0)
    np.testing.assert_allclose(ch.axis[2], [0.6, 0, 0.8])
    np.testing.assert_allclose(ch.gravity, [0, 0, -9.81])
    assert ch.mass[2] == pytest.approx(arm.chain(nominal=True).mass[2] + 0.1)
    assert arm.chain().work_vec is not ch.work_vec  # fresh scratch per call


@pytest.mark.skipif(not (ASSETS / "two_link.urdf").exists(), reason="assets/two_link.urdf not written yet")
def test_shipped_two_link_urdf():
    arm = Arm(ASSETS / "two_link.urdf", ["shoulder", "elbow"], payload_mass=0.5)
    assert arm.model.nq == 2 and arm.ee_frame == "ee"
    q, v, a = np.array([0.3, -0.5]), np.array([1.0, -2.0]), np.array([0.5, 3.0])
    np.testing.assert_allclose(arm.regressor(q, v, a) @ arm.phi_r(), arm.rnea(q, v, a), atol=1e-12)
    p_ee = arm.frame_placements(np.zeros(2))["ee"][1]
    np.testing.assert_allclose(p_ee, [0.55, 0, 0.5], atol=1e-12)
