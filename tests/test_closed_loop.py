"""Verification of the closed loop against the paper's equations and the simulated ground truth.

(a) r̃(t) = e^{A0 t} r̃(0)                                  (33)
(b) e_f of the w-filter (19)-(20) = e_f of (6) integrated with the true ė
(c) φ̂_r of the implementable law (21) = ∫ (14) with the true η
(d) exact time derivatives of η, η_f, η_L along the true vector field = right-hand sides
    of (16), (45), (51)
(f) tracking and a non-increasing V (71) on the 2-link presets, 30 % / 20 % mismatch, 20 s
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from tendonlab.control import reference as ref
from tendonlab.presets import load_preset
from tendonlab.sim.api import simulate
from tendonlab.sim.diagnostics import ground_truth
from tendonlab.sim.simulation import Simulation

from helpers_closed_loop import oracle_at


# ---------------------------------------------------------------------------------------------
def _observer_error_residual(dt: float, T: float = 0.06) -> float:
    res = simulate(load_preset("two_link", dt=dt), T, log_dt=dt, filter_offset=True)
    m = res.meta["m"]
    g = load_preset("two_link").gains
    A0 = np.array([[-g.kf1, 1.0], [-g.kf2, 0.0]])
    rt = res.r_tilde
    r0 = np.stack([rt[0, :m], rt[0, m:]])                  # (2, m): per tendon [r̃1; r̃2]
    worst = 0.0
    for k, t in enumerate(res.t):
        pred = expm(A0 * t) @ r0
        worst = max(worst, np.abs(np.concatenate([pred[0], pred[1]]) - rt[k]).max())
    return worst / np.abs(rt[0]).max()


def test_a_observer_error_follows_A0():
    """(33): r̃(t) = e^{A0 t} r̃(0), with r̃(0) ≠ 0 from offset filter states, to RK4 accuracy."""
    e1 = _observer_error_residual(2.5e-4)
    e2 = _observer_error_residual(1.25e-4)
    assert e1 < 1e-4, e1
    # it is integration error: 4th order (a factor 16 per halving; allow 10)
    assert e2 < e1 / 10, (e1, e2)


@pytest.fixture(scope="module")
def run_2s():
    return simulate(load_preset("two_link"), 2.0, log_dt=1e-3)


def test_b_velocity_free_filter_equals_6(run_2s):
    """(19)-(20) reproduce e_f of (6), which needs the unmeasurable ė."""
    r = run_2s
    scale = np.abs(r.e_f).max()
    assert scale > 1e-3
    assert np.abs(r.e_f - r.e_f6).max() < 1e-12 * scale + 1e-15


def test_c_implementable_adaptive_law_equals_14(run_2s):
    """(21), corrected, equals ∫ Γ Y_dᵀ η dt of (14) with the true η."""
    r = run_2s
    change = np.abs(r.phi_r_hat - r.phi_r_hat[0]).max()
    assert change > 1e-3                        # the estimates do move
    assert np.abs(r.phi_r_hat - r.phi_r14).max() < 1e-10 * change


# ---------------------------------------------------------------------------------------------
def _exact_rates(sim):
    """Exact d/dt of η, η_f, η_L along the true vector field, and the right-hand sides (16), (45), (51)."""
    x = sim.x
    L = sim.layout
    step = sim.step
    out, st, tsig, prm = oracle_at(sim, step, x)
    T = np.array([sim.t])
    truth = ground_truth(sim, x[None, :], sim._last_row[None, :], T)
    eta, rt = truth["eta"][0], truth["r_tilde"][0]
    m, n = sim.m, sim.n
    rt2 = rt[m:]
    q, qdot = L.q(x), L.qdot(x)
    theta, thetadot = L.theta(x), L.thetadot(x)
    arm = sim.arm
    f = sim.tensions(x[None, :])[0]
    qdd = arm.aba(q, qdot, -sim.J_j.T @ f)                            # (1)
    # tangent of all of ξ along the TRUE vector field
    ef = out["e_f"]
    tan = {
        "tsig": tsig.time_tangent(), "q": qdot, "theta": thetadot,
        "l": sim.J_j @ qdot + sim.R_a * thetadot,
        "w": ref.w_dot(out["e"], st["w"], prm),
        "phi_r_hat": sim.Gam * (tsig.Y_d.T @ eta),                     # (14), true η
        "phi_1_hat": out["phi_1_hat_dot"],
        "eps02": prm.kf2 * (theta - st["eps0"][:m]), "eps12": -prm.kf2 * st["eps1"][:m],
        "eps22": out["f_t"] - prm.kf2 * st["eps2"][:m],
    }
    args = ref.step2_args(tsig, q, theta, out["l"], st["w"], out["phi_r_hat"], st["phi1"],
                          st["eps0"], st["eps1"], st["eps2"], prm)
    d = ref.directional(ref.step2, args, tan)
    eta_f_dot = d["eta_f"]
    v0dot2 = -prm.kf2 * st["v0"][:m] + out["tau_a"]
    eta_L_dot = v0dot2 - d["u_L"]
    e = out["e"]
    edot = tsig.qd_d - qdot
    ef_dot = ref.w_dot(e, st["w"], prm) - prm.k * edot
    eta_dot = (tsig.qdd_d - qdd) + prm.alpha1 * edot + prm.alpha2 * ef_dot    # d/dt of (5)
    # right-hand sides
    J = sim.J
    FR = out["FR"]
    rhs45 = (-out["K_f"] * out["eta_f"] + out["W1"] @ (sim.phi_1 - st["phi1"])
             - J * (out["Omega1"] @ eta) + J * FR * rt2 + FR * out["eta_L"]) / J
    rhs51 = (-out["K_L"] * out["eta_L"] + out["W2"] @ (sim.phi_2 - st["phi2"]) + out["Omega3"] @ eta
             + out["Omega4"] @ rt2 - FR * out["eta_f"])
    model, data = arm.model, arm.data
    M = arm.mass_matrix(q)
    Vm = arm.coriolis_matrix(q, qdot)
    tau_d = tsig.Y_d @ sim.phi_r
    chi = ref.chi_compact(model, data, q, qdot, tsig.q_d, tsig.qd_d, tsig.qdd_d, ef, arm.damping,
                          prm.alpha1, prm.alpha2, prm.alpha3, tau_d=tau_d, V_m="pinocchio")
    rhs16 = np.linalg.solve(M, -Vm @ eta + tsig.Y_d @ (sim.phi_r - out["phi_r_hat"])
                            - prm.alpha2 * prm.k * M @ eta + chi + sim.J_j.T @ out["eta_f"]
                            + prm.k * prm.Ks * ef - prm.Ks * e)
    return (eta_dot, rhs16), (eta_f_dot, rhs45), (eta_L_dot, rhs51)


@pytest.mark.parametrize("name,ov", [("two_link", {}), ("two_link_sec9", {}), ("two_link_stiffening", {}),
                                     ("two_link", {"pretension.mode": "none"}), ("one_link", {})])
def test_d_closed_loop_error_equations(name, ov):
    """(16), (45), (51) with the corrected signs hold exactly along the simulated ground truth."""
    sim = Simulation(load_preset(name, **ov), filter_offset=True)   # r̃ ≠ 0 exercises the r̃2 terms
    worst = np.zeros(3)
    for _ in range(4):
        sim.advance(int(round(0.013 / sim.dt)))
        for i, (lhs, rhs) in enumerate(_exact_rates(sim)):
            worst[i] = max(worst[i], np.abs(lhs - rhs).max() / np.abs(lhs).max())
    assert np.all(worst < 1e-9), dict(zip(("(16)", "(45)", "(51)"), worst))


def test_d_printed_sign_of_45_is_wrong():
    """The paper's (40)/(45) print +JΩ1η; with that sign the identity fails (erratum 9)."""
    sim = Simulation(load_preset("two_link"))
    sim.advance(200)
    x = sim.x
    out, st, _, _ = oracle_at(sim, sim.step, x)
    eta = ground_truth(sim, x[None, :], sim._last_row[None, :], np.array([sim.t]))["eta"][0]
    (_, _), (lhs, rhs), _ = _exact_rates(sim)
    flipped = rhs + 2 * (out["Omega1"] @ eta)
    assert np.abs(lhs - rhs).max() < 1e-9 * np.abs(lhs).max()
    assert np.abs(lhs - flipped).max() > 1e-3 * np.abs(lhs).max()


# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["two_link", "two_link_sec9"])
def test_f_tracking_and_lyapunov(name):
    pr = load_preset(name)
    assert pr.mismatch.link_percent == 30.0 and pr.mismatch.actuator_percent == 20.0
    res = simulate(pr, 20.0, log_dt=2e-3)
    t, e = res.t, np.abs(res.e).max(axis=1)
    first = e[t < 2.0].max()
    last = e[t >= 18.0].max()
    assert last <= 0.05 * first, (first, last)
    dV = np.diff(res.V)
    # "beyond integration error": V is a sum of terms of size up to 6e4; its increments are at the
    # round-off of that sum, so allow 1e-12 relative and nothing more.
    assert dV.max() <= 1e-12 * res.V[0], dV.max()
