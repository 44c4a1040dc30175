"""tendonlab.plant and tendonlab.model.elastic: numba link dynamics against Pinocchio, tendon laws
against finite differences, and the full plant (1)-(3) against energy conservation / balance."""
from __future__ import annotations

from types import SimpleNamespace

import numba
import numpy as np
import pytest
from numba.core.runtime import _nrt_python, rtsys

from tendonlab.model.arm import Arm
from tendonlab.model.elastic import (
    LAW_LINEAR,
    LAW_STIFFENING,
    law_params,
    tendon_energy,
    tendon_law,
    tension_to_elongation,
    tension_to_elongation_many,
)
from tendonlab.plant import Plant, link_accel, plant_rhs

# ----------------------------------------------------------------------------- test URDFs


def chain_urdf(n, *, planar=False):
    """Serial chain. planar: vertical x-z plane, axes y, links along x (uniform rods).
    Otherwise: tilted joint origins (rpy), offsets off the link axis, axes y / z / unaligned / x,
    full inertia tensors, a locked rotor on the base and the tip "ee" link."""
    out = ['<?xml version="1.0"?>', '<robot name="chain">', '<link name="base"/>']
    lengths = [0.3, 0.25, 0.2]
    masses = [1.0, 0.6, 0.4]
    axes = ["0 1 0", "0 0 1", "0.48 -0.6 0.64"]
    for i in range(n):
        L, m = lengths[i], masses[i]
        if planar:
            com, inertia = (L / 2, 0, 0), (m * 2e-4, m * L * L / 12, m * L * L / 12, 0, 0, 0)
            xyz, rpy, axis = ("0 0 0.5" if i == 0 else f"{lengths[i - 1]} 0 0"), "0 0 0", "0 1 0"
        else:
            com, inertia = (L / 2, 0.01 * (i + 1), -0.015), (0.003, 0.011, 0.012, 0.0008, -0.0004, 0.0003)
            xyz = "0.01 -0.02 0.5" if i == 0 else f"{lengths[i - 1]} {0.03 * i} {-0.02 * i}"
            rpy, axis = f"{0.3 + 0.2 * i} {-0.4 + 0.3 * i} {0.25 * i}", axes[i]
        ixx, iyy, izz, ixy, ixz, iyz = inertia
        out.append(
            f'<link name="link{i + 1}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/><mass value="{m}"/>'
            f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial></link>'
        )
        parent = "base" if i == 0 else f"link{i}"
        out.append(
            f'<joint name="j{i + 1}" type="revolute"><parent link="{parent}"/><child link="link{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'<limit lower="-3" upper="3" effort="10" velocity="10"/><dynamics damping="{0.05 + 0.02 * i}"/></joint>'
        )
    out.append('<link name="rotor_link"><inertial><mass value="1e-6"/>'
               '<inertia ixx="1e-10" iyy="1e-10" izz="1e-10" ixy="0" ixz="0" iyz="0"/></inertial></link>')
    out.append('<joint name="rotor_1" type="continuous"><parent link="base"/><child link="rotor_link"/>'
               '<origin xyz="-0.2 0 0.1"/><axis xyz="0 1 0"/></joint>')
    out.append(f'<link name="ee"/><joint name="ee_joint" type="fixed"><parent link="link{n}"/><child link="ee"/>'
               f'<origin xyz="{lengths[n - 1]} 0 0"/></joint>')
    out.append("</robot>")
    return "\n".join(out)


def make_arm(tmp_path, n, planar=False, payload=0.0):
    path = tmp_path / f"chain{n}{'p' if planar else ''}.urdf"
    path.write_text(chain_urdf(n, planar=planar))
    return Arm(path, [f"j{i + 1}" for i in range(n)], payload_mass=payload)


# ----------------------------------------------------------------------------- link_accel


@pytest.mark.parametrize("n", [1, 2, 3])
def test_link_accel_matches_pinocchio_aba(tmp_path, n):
    arm = make_arm(tmp_path, n, payload=0.25)
    ch = arm.chain()
    rng = np.random.default_rng(10 + n)
    out = np.empty(n)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, n)
        v = rng.uniform(-4, 4, n)
        tau = rng.uniform(-3, 3, n)
        link_accel(q, v, tau, *ch, out)
        ref = arm.aba(q, v, tau)
        worst = max(worst, np.abs(out - ref).max() / np.abs(ref).max())
    assert worst <= 1e-12, worst


def test_link_accel_aliasing_and_planar(tmp_path):
    arm = make_arm(tmp_path, 2, planar=True)
    ch = arm.chain()
    q, v, tau = np.array([0.4, -1.1]), np.array([1.0, 2.0]), np.array([0.3, -0.2])
    ref = arm.aba(q, v, tau)
    buf = tau.copy()
    link_accel(q, v, buf, *ch, buf)  # tau and out may be the same array
    np.testing.assert_allclose(buf, ref, rtol=1e-12)


@numba.njit(cache=True)
def _call_many(k, q, v, tau, rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat, out):
    s = 0.0
    for _ in range(k):
        link_accel(q, v, tau, rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat, out)
        s += out[0]
    return s


def test_link_accel_does_not_allocate(tmp_path):
    arm = make_arm(tmp_path, 2)
    ch = arm.chain()
    q, v, tau, out = np.array([0.1, 0.2]), np.array([0.3, 0.4]), np.zeros(2), np.empty(2)
    _call_many(1, q, v, tau, *ch, out)
    was_enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        counts = []
        for k in (10, 10_000):  # unboxing the arguments from Python costs a fixed number of meminfos
            before = rtsys.get_allocation_stats()
            _call_many(k, q, v, tau, *ch, out)
            after = rtsys.get_allocation_stats()
            counts.append(after.alloc - before.alloc)
    finally:
        if not was_enabled:
            _nrt_python.memsys_disable_stats()
    assert counts[0] == counts[1] <= 14


# ----------------------------------------------------------------------------- tendon laws

LAWS = [
    (LAW_LINEAR, 2.0e4, 0.0, False),
    (LAW_STIFFENING, 2.0e4, 5.0e9, False),
    (LAW_LINEAR, 2.0e4, 0.0, True),
    (LAW_STIFFENING, 2.0e4, 5.0e9, True),
]


@pytest.mark.parametrize("law", LAWS)
def test_tendon_law_derivatives_against_finite_differences(law):
    code, k1, k3, pull_only = law
    l = np.concatenate([np.linspace(-4e-3, -1e-4, 7), np.linspace(1e-4, 4e-3, 7)])  # away from the kink at 0
    h = 1e-7
    f, fp, fpp = (np.empty_like(l) for _ in range(3))
    fa, fpa, fppa = (np.empty_like(l) for _ in range(3))
    fb, fpb, fppb = (np.empty_like(l) for _ in range(3))
    tendon_law(l, code, k1, k3, pull_only, f, fp, fpp)
    tendon_law(l + h, code, k1, k3, pull_only, fa, fpa, fppa)
    tendon_law(l - h, code, k1, k3, pull_only, fb, fpb, fppb)
    np.testing.assert_allclose((fa - fb) / (2 * h), fp, rtol=1e-7, atol=1e-6 * k1)
    np.testing.assert_allclose((fpa - fpb) / (2 * h), fpp, rtol=1e-6, atol=1e-3)
    assert np.all(fp[l > 0] > 0)
    if pull_only:
        assert np.all(f[l < 0] == 0) and np.all(fp[l < 0] == 0) and np.all(fpp[l < 0] == 0)
    # the energy is the integral of f: dE/dl = f
    dE = [(tendon_energy([x + h], code, k1, k3, pull_only) - tendon_energy([x - h], code, k1, k3, pull_only)) / (2 * h)
          for x in l]
    np.testing.assert_allclose(dE, f, rtol=1e-6, atol=1e-9 * k1)
    assert tendon_energy(np.zeros(3), code, k1, k3, pull_only) == 0.0


@pytest.mark.parametrize("code, k1, k3", [(LAW_LINEAR, 2e4, 0.0), (LAW_STIFFENING, 2e4, 5e7), (LAW_STIFFENING, 2e4, 5e9),
                                          (LAW_STIFFENING, 1.0, 1e12)])
def test_tension_to_elongation_inverts(code, k1, k3):
    l = np.concatenate([-np.logspace(-9, -1, 30), [0.0], np.logspace(-9, -1, 30)])
    f, fp, fpp = (np.empty_like(l) for _ in range(3))
    tendon_law(l, code, k1, k3, False, f, fp, fpp)
    back = np.empty_like(f)
    tension_to_elongation_many(f, code, k1, k3, back)
    np.testing.assert_allclose(back, l, rtol=1e-13, atol=0)
    assert tension_to_elongation(f[40], code, k1, k3) == back[40]


def test_law_params():
    lin = SimpleNamespace(law="linear", K=3e4, k1=1.0, k3=2.0, pull_only=False)
    assert law_params(lin) == (LAW_LINEAR, 3e4, 0.0, False)
    st = SimpleNamespace(law="stiffening", K=3e4, k1=2e4, k3=5e7, pull_only=True)
    assert law_params(st) == (LAW_STIFFENING, 2e4, 5e7, True)
    with pytest.raises(ValueError):
        law_params(SimpleNamespace(law="cubic", K=1, k1=1, k3=1, pull_only=False))


# ----------------------------------------------------------------------------- the full plant (1)-(3)

J_J = 0.02 * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]])  # [m], 2 links, 3 tendons


def make_plant(tmp_path, law, B, damping=True):
    arm = make_arm(tmp_path, 2, planar=True)
    if not damping:
        arm.damping[:] = 0.0
    return Plant(arm, J_J, R_a=0.01, J=0.01, B=B, elasticity=law)


LINEAR = SimpleNamespace(law="linear", K=2.0e4, k1=0.0, k3=0.0, pull_only=False)
STIFF = SimpleNamespace(law="stiffening", K=0.0, k1=2.0e4, k3=2.0e9, pull_only=False)


def initial_state(plant):
    q = np.array([-0.7, 0.9])
    v = np.array([1.5, -2.0])
    # stretch the tendons by 2-3 mm: l = J_j q + R_a theta
    l0 = np.array([2.0e-3, 3.0e-3, 2.5e-3])
    theta = (l0 - plant.J_j @ q) / plant.R_a
    thetad = np.array([3.0, -2.0, 1.0])
    return np.concatenate([q, v, theta, thetad])


def test_plant_rhs_matches_pinocchio(tmp_path):
    plant = make_plant(tmp_path, STIFF, B=0.02)
    x = initial_state(plant)
    tau_a = np.array([0.1, -0.2, 0.05])
    dx = plant.rhs(x, tau_a)
    q, v, theta, thetad = plant.split(x)
    l = J_J @ q + 0.01 * theta
    f = 2e4 * l + 2e9 * l**3
    np.testing.assert_allclose(plant.tension(x), f, rtol=1e-14)
    np.testing.assert_array_equal(dx[:2], v)
    np.testing.assert_allclose(dx[2:4], plant.arm.aba(q, v, -J_J.T @ f), rtol=1e-12)  # eq. (1)
    np.testing.assert_array_equal(dx[4:7], thetad)
    np.testing.assert_allclose(dx[7:], (tau_a - 0.02 * thetad - 0.01 * f) / 0.01, rtol=1e-13)  # eq. (2)


def rk4(f, x, t, dt):
    k1 = f(t, x)
    k2 = f(t + dt / 2, x + dt / 2 * k1)
    k3 = f(t + dt / 2, x + dt / 2 * k2)
    k4 = f(t + dt, x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def energy_drift(plant, dt, T=0.5):
    x = initial_state(plant)
    e0 = plant.energy(x)
    scale = abs(e0 - plant.arm.potential_energy(x[:2]))  # kinetic + tendon energy at t = 0
    zero = np.zeros(3)
    worst = 0.0
    for k in range(int(round(T / dt))):
        x = rk4(lambda t, y: plant.rhs(y, zero), x, k * dt, dt)
        worst = max(worst, abs(plant.energy(x) - e0))
    return worst / scale


@pytest.mark.parametrize("law", [LINEAR, STIFF], ids=["linear", "stiffening"])
def test_energy_is_conserved_without_damping(tmp_path, law):
    """B = 0, F_d = 0, tau_a = 0: link + rotor + tendon energy is constant; RK4 error is 4th order."""
    plant = make_plant(tmp_path, law, B=0.0, damping=False)
    d1 = energy_drift(plant, 4e-3)
    d2 = energy_drift(plant, 2e-3)
    print(f"{law.law}: relative energy drift {d1:.3e} (dt = 4e-3), {d2:.3e} (dt = 2e-3), ratio {d1 / d2:.1f}")
    assert d1 < 1e-3 and d2 < 2e-5
    # at least 4th order (2^4 = 16); the energy error of RK4 on a near-harmonic oscillation is
    # O(dt^5) (|R(i w dt)| = 1 - (w dt)^6 / 144), so ~32 is observed.
    assert 12.0 < d1 / d2 < 64.0


def balance_error(plant, dt, T=0.5):
    """E(t) - E(0) - int_0^t (power_in - dissipation) along RK4, with the integral as an extra state."""
    m = plant.m

    def tau_a(t):
        return 0.05 * np.sin(7.0 * t + np.arange(m)) + 0.02

    def f(t, y):
        x = y[:-1]
        ua = tau_a(t)
        return np.concatenate([plant.rhs(x, ua), [plant.power_in(x, ua) - plant.dissipation(x)]])

    y = np.concatenate([initial_state(plant), [0.0]])
    e0 = plant.energy(y[:-1])
    worst, work = 0.0, 0.0
    for k in range(int(round(T / dt))):
        y = rk4(f, y, k * dt, dt)
        worst = max(worst, abs(plant.energy(y[:-1]) - e0 - y[-1]))
        work = max(work, abs(y[-1]))
    return worst, work


@pytest.mark.parametrize("law", [LINEAR, STIFF], ids=["linear", "stiffening"])
def test_energy_balance_with_damping_and_input(tmp_path, law):
    plant = make_plant(tmp_path, law, B=0.02)
    assert np.all(plant.arm.damping > 0)
    e1, w = balance_error(plant, 2e-3)
    e2, _ = balance_error(plant, 1e-3)
    print(f"{law.law}: |E - E0 - W| {e1:.3e} J (dt = 2e-3), {e2:.3e} J (dt = 1e-3); max |W| = {w:.3e} J")
    assert w > 1e-2  # the input and the damping do move energy
    assert e1 < 1e-6 * w * 10 and e2 < e1 / 8
