"""Open-loop torque replay (tendonlab.sim.openloop): CSV validation, zero-order hold, the plant.

What is asserted, and why the tolerances are what they are:

* ZOH: the logged τ_a is the torque held over each step, so it must equal the table
  *exactly* (no tolerance) -- including a change between two grid points (applies from
  the next grid point) and one exactly on a grid point (applies from that step).
* Initial state: exactly Simulation.reset()'s plant state (same code path).
* Plant: an independent integration (scipy's DOP853 of H2's ``Plant.rhs``, segment by
  segment of the piecewise-constant input) agrees to 1e-9 rad (observed ~1e-11: RK4's
  global error at the preset's dt is tiny on these modes over 0.1 s).
* Energy: E(T) − E(0) = ∫ (τ_a·θ̇ − q̇ᵀF_d q̇ − θ̇ᵀBθ̇) dt, with the integral by the
  trapezoid rule at every step (the input is constant within a step): O(dt²) per unit
  time; observed 2e-7 of the energy throughput, asserted < 1e-5.
* Closed loop: replaying the closed loop's own τ_a (logged at every step) reproduces its
  q. The closed loop's τ_a varies *within* a step (each RK4 stage recomputes it) while
  the replay holds one value per step, so the input differs by O(dt·τ̇_a) and q by O(dt)
  over a fixed time; holding the step average (τ_s + τ_{s+1})/2 instead cuts that to
  O(dt²). Both bounds and both orders (halving dt) are asserted.
  This is done at dt/4 and dt/8 of the preset's: at the preset's dt the fast (η_f, η_L)
  mode has |λ|·dt ≈ 1.6 -- inside RK4's stability region but not resolved -- so in the
  first ~50 ms (the e(0) transient) τ_a alternates from step to step (second differences
  as large as the signal) and no hold of per-step samples can match the stage torques.
  After the transient τ_a is smooth; the orders only show once the mode is resolved.
"""
from __future__ import annotations

import numpy as np
import pytest

from tendonlab.errors import DivergenceError, PresetError
from tendonlab.presets import load_preset
from tendonlab.sim.openloop import (REPLAY_KEYS, read_torque_csv, replay, replay_torques,
                                    rows_of_steps)
from tendonlab.sim.simulation import Simulation


@pytest.fixture(scope="module")
def preset():
    return load_preset("two_link")


@pytest.fixture(scope="module")
def sim(preset):
    return Simulation(preset)


def _balanced_tau(sim):
    """τ_a = R_a f_t(0): the torque that holds the rotors against the initial tensions."""
    sim.reset()
    return sim.R_a * sim.tensions(sim.x[None, :])[0]


def _write_csv(path, t, tau, header=None):
    m = tau.shape[1]
    header = header or "t," + ",".join(f"tau_{i + 1}" for i in range(m))
    rows = [header] + [",".join(f"{v:.17g}" for v in (ti, *row)) for ti, row in zip(t, tau)]
    path.write_text("\n".join(rows) + "\n")
    return path


# ------------------------------------------------------------------------------------------
# CSV validation
# ------------------------------------------------------------------------------------------

def test_reads_a_valid_csv(tmp_path):
    p = tmp_path / "tau.csv"
    p.write_text("t, tau_1, tau_2, tau_3\n0, 1, 2, 3\n0.5, 4, 5, 6\n\n")
    t, tau = read_torque_csv(p, 3)
    assert t.tolist() == [0.0, 0.5]
    assert tau.tolist() == [[1, 2, 3], [4, 5, 6]]


@pytest.mark.parametrize("text, where, value, reason", [
    ("0,1,2,3\n0.1,1,2,3\n", "row 1", "0,1,2,3", "header row is required"),
    ("t,tau_1,tau_2\n0,1,2\n", "row 1 (header)", "t,tau_1,tau_2", "expected 4 columns"),
    ("time,a,b,c\n0,1,2,3\n", "row 1, column 1", "time", "first column must be the time"),
    ("t,tau_1,tau_2,tau_3\n", "<file>", "t,tau_1,tau_2,tau_3", "no data rows"),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.1,1,2\n", "row 3", "0.1,1,2", "expected 4 columns"),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.1,1,x,3\n", "row 3, column 3 (tau_2)", "x", "not a finite number"),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.1,1,nan,3\n", "row 3, column 3 (tau_2)", "nan", "not a finite number"),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.1,inf,2,3\n", "row 3, column 2 (tau_1)", "inf", "not a finite number"),
    ("t,tau_1,tau_2,tau_3\n0,1,2,3\n0.2,1,2,3\n0.2,1,2,3\n", "row 4, column 1 (t)", "0.2",
     "strictly increasing"),
    ("t,tau_1,tau_2,tau_3\n0.1,1,2,3\n0.2,1,2,3\n", "row 2, column 1 (t)", "0.1", "must be <= 0"),
])
def test_bad_csv_names_file_row_column_and_value(tmp_path, text, where, value, reason):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(PresetError) as ei:
        read_torque_csv(p, 3)
    msg = str(ei.value)
    assert str(p) in msg and where in msg and repr(value) in msg and reason in msg, msg
    assert "\n" not in msg


def test_missing_csv(tmp_path):
    with pytest.raises(PresetError, match="cannot read the torque CSV"):
        read_torque_csv(tmp_path / "nope.csv", 3)


# ------------------------------------------------------------------------------------------
# zero-order hold and the initial state
# ------------------------------------------------------------------------------------------

def test_rows_of_steps():
    dt = 0.5e-3
    t = np.array([0.0, 0.0102, 0.02])
    idx = rows_of_steps(t, 50, dt)
    steps = np.arange(50)
    assert (idx[steps * dt < 0.0102] == 0).all()
    assert idx[steps == 21].tolist() == [1] and idx[steps == 20].tolist() == [0]   # 0.0105 is the first grid point ≥ 0.0102
    assert (idx[(steps >= 21) & (steps < 40)] == 1).all()
    assert (idx[steps >= 40] == 2).all()                # 40·dt = 0.02 exactly (within 1e-6 dt)


def test_step_input_is_held_exactly(tmp_path, preset, sim):
    tau0 = _balanced_tau(sim)
    step = np.array([0.05, -0.03, 0.02])
    t = np.array([-1.0, 0.0102, 0.02])                  # a row before 0, one between grid points, one on
    tau = np.vstack([tau0, tau0 + step, tau0 - step])
    csv = _write_csv(tmp_path / "step.csv", t, tau)
    res = replay(preset, csv, 0.03, log_dt=preset.dt)
    assert set(REPLAY_KEYS) <= set(res.keys())
    tt, ta = res["t"], res["tau_a"]
    dt = preset.dt
    assert len(tt) == round(0.03 / dt) + 1 and np.allclose(np.diff(tt), dt)
    t_on = np.ceil(0.0102 / dt) * dt                    # first grid point at or after 0.0102
    assert t_on > 0.0102                                # (not on the grid, for the dt used here)
    np.testing.assert_array_equal(ta[tt < 0.0102], np.broadcast_to(tau[0], ta[tt < 0.0102].shape))
    mid = (tt > 0.0102) & (tt < 0.02 - 1e-9)
    assert tt[mid][0] == pytest.approx(t_on)
    np.testing.assert_array_equal(ta[mid], np.broadcast_to(tau[1], ta[mid].shape))
    late = tt >= 0.02 - 1e-9
    np.testing.assert_array_equal(ta[late], np.broadcast_to(tau[2], ta[late].shape))
    # the step really acts: the rotor accelerations jump with it
    thd = res["thetadot"]
    acc = np.diff(thd, axis=0) / preset.dt
    i = int(np.argmin(np.abs(tt - t_on)))
    jump = (acc[i] - acc[i - 1]) - (acc[i - 1] - acc[i - 2])     # minus the smooth trend
    np.testing.assert_allclose(jump, step / sim.J, rtol=0.02)


def test_initial_state_is_the_simulations(preset, sim):
    tau0 = _balanced_tau(sim)
    res = replay_torques(preset, [0.0], tau0[None, :], 0.01, sim=sim)
    sim.reset()
    n, m = sim.n, sim.m
    x0 = sim.xp[:2 * n + 2 * m]
    np.testing.assert_array_equal(res["q"][0], x0[:n])
    np.testing.assert_array_equal(res["qdot"][0], x0[n:2 * n])
    np.testing.assert_array_equal(res["theta"][0], x0[2 * n:2 * n + m])
    np.testing.assert_array_equal(res["thetadot"][0], x0[2 * n + m:])
    np.testing.assert_allclose(res["tension"][0], sim.snapshot().tension, rtol=1e-12)
    assert (res["tension"][0] > 0).all()                  # pretensioned


def test_default_duration_is_the_last_row(tmp_path, preset, sim):
    tau0 = _balanced_tau(sim)
    csv = _write_csv(tmp_path / "d.csv", np.array([0.0, 0.04]), np.vstack([tau0, tau0]))
    res = replay(preset, csv)
    assert res.duration == pytest.approx(0.04)
    assert res.status == "ok"
    out = res.save(tmp_path / "r.npz")
    with np.load(out) as z:
        assert {"t", "q", "qdot", "theta", "thetadot", "tension", "tau_a", "preset_toml", "version"} <= set(z.files)
        assert load_preset("two_link").name in str(z["preset_toml"])


# ------------------------------------------------------------------------------------------
# the plant
# ------------------------------------------------------------------------------------------

def _plant(sim):
    from tendonlab.plant import Plant
    return Plant(sim.arm, sim.J_j, sim.R_a, sim.J, sim.B, sim.preset.elasticity)


def test_matches_an_independent_integration(preset, sim):
    from scipy.integrate import solve_ivp
    tau0 = _balanced_tau(sim)
    t_rows = np.array([0.0, 0.05])
    tau_rows = np.vstack([tau0, tau0 + np.array([0.1, -0.05, 0.05])])
    T = 0.1
    res = replay_torques(preset, t_rows, tau_rows, T, sim=sim, log_dt=preset.dt)
    plant = _plant(sim)
    x = np.concatenate([res["q"][0], res["qdot"][0], res["theta"][0], res["thetadot"][0]])
    for a, b, tau in ((0.0, 0.05, tau_rows[0]), (0.05, T, tau_rows[1])):
        sol = solve_ivp(lambda t, y: plant.rhs(y, tau), (a, b), x, method="DOP853", rtol=1e-11, atol=1e-12)
        x = sol.y[:, -1]
    n, m = sim.n, sim.m
    assert res["t"][-1] == pytest.approx(T)
    assert np.abs(res["q"][-1] - res["q"][0]).max() > 0.03        # it moved
    np.testing.assert_allclose(res["q"][-1], x[:n], atol=1e-9)
    np.testing.assert_allclose(res["theta"][-1], x[2 * n:2 * n + m], atol=1e-9)
    np.testing.assert_allclose(res["qdot"][-1], x[n:2 * n], atol=1e-8)


def test_energy_balance(preset, sim):
    tau0 = _balanced_tau(sim)
    rng = np.random.default_rng(3)
    t_rows = np.arange(0.0, 0.3, 0.02)
    tau_rows = tau0 + rng.normal(0, 0.05, (len(t_rows), sim.m))
    res = replay_torques(preset, t_rows, tau_rows, 0.3, sim=sim, log_dt=preset.dt)
    plant = _plant(sim)
    X = np.hstack([res["q"], res["qdot"], res["theta"], res["thetadot"]])
    E = np.array([plant.energy(x) for x in X])
    tau = res["tau_a"]
    # per step the held torque is tau[s]: power τ_s·θ̇ integrated by the trapezoid rule
    pin = np.einsum("ij,ij->i", tau[:-1], res["thetadot"][:-1]) + np.einsum("ij,ij->i", tau[:-1], res["thetadot"][1:])
    diss = np.array([plant.dissipation(x) for x in X])
    W = np.sum(0.5 * pin * preset.dt) - np.sum(0.5 * (diss[:-1] + diss[1:]) * preset.dt)
    scale = np.sum(np.abs(0.5 * pin) * preset.dt) + np.sum(diss) * preset.dt
    assert abs(E[-1] - E[0]) > 0.1 * scale                          # energy really flows
    assert abs((E[-1] - E[0]) - W) < 1e-5 * scale, (E[-1] - E[0], W, scale)


def test_divergence_keeps_the_data(preset, sim):
    # an absurd torque spins the rotors beyond any sensible speed within a fraction of a second
    tau = np.full((1, sim.m), 1e5)
    with pytest.raises(DivergenceError) as ei:
        replay_torques(preset, [0.0], tau, 1.0, sim=sim)
    res = ei.value.result
    assert res.status.startswith("simulation diverged")
    assert 0 < res.duration < 1.0 and np.isfinite(res["q"]).all()


# ------------------------------------------------------------------------------------------
# replaying the closed loop's own torques
# ------------------------------------------------------------------------------------------

def _closed_loop(preset, T):
    s = Simulation(preset, log_dt=preset.dt)
    s.advance(int(round(T / preset.dt)))
    s.finish()
    h = s.history()
    return s, h


def _replay_errors(preset, T):
    """max |q_replay − q_closed| for the sampled and the step-averaged hold, and the motion."""
    s, h = _closed_loop(preset, T)
    t, tau = h["t"], h["tau_a"]
    errs = []
    for hold in (tau, np.vstack([0.5 * (tau[:-1] + tau[1:]), tau[-1:]])):
        r = replay_torques(preset, t, hold, T, sim=s, log_dt=preset.dt)
        assert np.allclose(r["t"], h["t"])
        errs.append(float(np.max(np.abs(r["q"] - h["q"]))))
    return errs[0], errs[1], float(np.max(np.abs(h["q"] - h["q"][0])))


@pytest.fixture(scope="module")
def refined(preset):
    """Closed loop vs replay at dt/4 and dt/8 over 0.1 s (see the module docstring)."""
    return {k: _replay_errors(preset.replace(dt=preset.dt / k), 0.1) for k in (4, 8)}


def test_replaying_the_closed_loop_reproduces_it(refined):
    plain, avg, motion = refined[8]
    assert motion > 0.05                           # the arm really moves (the e(0) transient)
    assert plain < 0.04 * motion, (plain, motion)  # observed 2.0e-2·motion: O(dt) sample-and-hold
    assert avg < 5e-3 * motion, (avg, motion)      # observed 2.3e-3·motion: O(dt²)


def test_replay_error_order_in_dt(refined):
    """Sample-and-hold error O(dt): halving dt about halves it; the step average O(dt²)."""
    (p4, a4, _), (p8, a8, _) = refined[4], refined[8]
    assert 1.5 < p4 / p8 < 2.6, (p4, p8)
    assert 3.0 < a4 / a8 < 5.5, (a4, a8)
