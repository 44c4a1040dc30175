"""The compiled controller kernel against the independent numpy oracle, and its inputs.

The kernel writes u_L's 1 + n + m directional derivatives out by the chain rule; the
oracle gets them by complex step of a plain implementation of (41). They must agree
to round-off at states along real runs, for every tendon law and pretension mode.
"""
from __future__ import annotations

import inspect

import numpy as np
import pytest

from tendonlab.control import kernel as K
from tendonlab.control.controller import Controller
from tendonlab.control.measurement import Measurement
from tendonlab.presets import load_preset
from tendonlab.sim.simulation import Simulation

from helpers_closed_loop import ctrl_states, measurement, oracle_at

CASES = {
    "sec9 (smooth pretension)": ("two_link_sec9", {}),
    "default geared": ("two_link", {}),
    "stiffening tendons": ("two_link_stiffening", {}),
    "constant pretension": ("two_link_sec9", {"pretension.mode": "constant"}),
    "no pretension": ("two_link_sec9", {"pretension.mode": "none"}),
    "three links": ("three_link", {}),
    "one link": ("one_link", {}),
}


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("case", list(CASES))
def test_kernel_matches_oracle_along_a_run(case):
    name, ov = CASES[case]
    sim = Simulation(load_preset(name, **ov), filter_offset=True)
    ctl = Controller(sim)
    worst = {}
    for _ in range(3):
        sim.advance(int(round(0.02 / sim.dt)))
        x = sim.x
        out, st, _, _ = oracle_at(sim, sim.step, x)
        got = ctl.evaluate(sim.step, measurement(sim, x), st["xc"])
        cl = sim.layout.ctrl
        pairs = {
            "tau_a (48)": (got.tau_a, out["tau_a"]),
            "eta_f (11)": (got.eta_f, out["eta_f"]),
            "eta_L (39)": (got.eta_L, out["eta_L"]),
            "u_L (41)": (got.u_L, out["u_L"]),
            "f_d (13)": (got.f_d, out["f_d"]),
            "K_f (43)": (got.K_f, out["K_f"]),
            "K_L (49)": (got.K_L, out["K_L"]),
            "phi_r_hat (21)": (got.phi_r_hat, out["phi_r_hat"]),
            "phi_1_hat_dot (44)": (got.dxc[cl.phi1:cl.phi1 + 2 * sim.m], out["phi_1_hat_dot"]),
            "phi_2_hat_dot (50)": (got.dxc[cl.phi2:cl.phi2 + 2 * sim.m], out["phi_2_hat_dot"]),
        }
        for key, (a, b) in pairs.items():
            worst[key] = max(worst.get(key, 0.0), _rel(a, b))
    bad = {k: v for k, v in worst.items() if v > 1e-9}
    assert not bad, f"{case}: kernel differs from the oracle: {bad}"


def test_kernel_signature_admits_only_measurements():
    """The compiled controller has no parameter through which q̇, θ̇ or true parameters could enter."""
    params = list(inspect.signature(K.controller_eval_for(2, 3, 9).py_func).parameters)
    assert params == ["j", "sig_qd", "sig_qd1", "sig_qd2", "sig_Y", "sig_Yd", "sig_Ydd",
                      "q", "theta", "tension",
                      "xc", "gp", "Gam", "Gam1", "Gam2", "J_j", "P", "N", "R_a",
                      "wk", "dxc", "tau", "logrow"]
    # the integrator hands it the measurement built by measure(), and nothing of the plant state
    from tendonlab.sim import integrator
    src = inspect.getsource(integrator.closed_loop_for(2, 3, 9).closed_loop_rhs.py_func)
    call = src[src.index("controller_eval("):src.index(")", src.index("controller_eval("))]
    assert "q, theta, f," in call and "xp" not in call and "v," not in call


def test_controller_takes_a_measurement_and_nothing_else():
    sim = Simulation(load_preset("two_link"))
    ctl = Controller(sim)
    x = sim.x
    st = ctrl_states(sim, x)
    with pytest.raises(TypeError):
        ctl.evaluate(0, (x[:2], x[4:7], np.ones(3)), st["xc"])
    out = ctl.evaluate(0, measurement(sim, x), st["xc"])
    assert isinstance(measurement(sim, x), Measurement)
    # initial tensions equal f_d(0): eta_f(0) = 0 (actuators pre-positioned)
    assert np.max(np.abs(out.eta_f)) < 1e-9 * np.max(np.abs(out.f_d))


def test_gains_change_between_steps_and_keep_filters_continuous():
    sim = Simulation(load_preset("two_link"))
    sim.advance(100)
    L = sim.layout
    x = sim.x
    e = sim._last_qd - L.q(x)
    ef = L.w(x) - sim.gains["k"] * e
    sim.set_gain("k", 2.0)
    x2 = sim.x
    np.testing.assert_allclose(L.w(x2) - 2.0 * e, ef, rtol=0, atol=1e-15)
    phr = sim._split_row(sim._last_row)["phi_r_hat"].copy()
    sim.set_adaptation("Gamma", 0.5)
    np.testing.assert_allclose(sim._split_row(sim._last_row)["phi_r_hat"], phr, rtol=1e-13, atol=1e-15)
    sim.set_frozen(True)
    np.testing.assert_allclose(sim._split_row(sim._last_row)["phi_r_hat"], phr, rtol=1e-13, atol=1e-15)
    sim.advance(50)
    np.testing.assert_allclose(sim._split_row(sim._last_row)["phi_r_hat"], phr, rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError):
        sim.set_gain("alpha1", -1.0)
    with pytest.raises(KeyError):
        sim.set_gain("nope", 1.0)


def test_compiled_sizes_are_enforced():
    """The kernel is compiled per (n, m, p) without bounds checks, so it refuses arrays of other sizes."""
    sim = Simulation(load_preset("two_link"))
    ctl = Controller(sim)
    x = sim.x
    st = ctrl_states(sim, x)
    ok = ctl.evaluate(0, measurement(sim, x), st["xc"])
    assert ok.tau_a.shape == (sim.m,)
    wrong = K.controller_eval_for(sim.n, sim.m + 1, sim.p)       # compiled for 4 tendons
    ch = sim.source.chunk(0, 1)
    m = measurement(sim, x)
    with pytest.raises(ValueError, match="sizes differ"):
        wrong(0, ch.qd, ch.qd1, ch.qd2, ch.Y, ch.Yd, ch.Ydd, np.ascontiguousarray(m.q),
              np.ascontiguousarray(m.theta), np.ascontiguousarray(m.tension), st["xc"].copy(),
              sim.gp, sim.Gam, sim.Gam1, sim.Gam2, sim.J_j, sim.P, sim.N, sim.R_a,
              K.make_workspace(sim.n, sim.m + 1, sim.p), np.zeros(sim.layout.nc), np.zeros(sim.m + 1),
              np.zeros(K.log_width(sim.m + 1, sim.p)))
