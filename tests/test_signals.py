"""Time-only signals: Y_d on the half-step grid and its two time derivatives (derivation §11.2)."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tendonlab.presets import load_preset
from tendonlab.sim.simulation import Simulation


@pytest.mark.parametrize("name", ["two_link_sec9", "two_link", "two_link_p2p", "three_link"])
def test_regressor_and_its_derivatives(name):
    sim = Simulation(load_preset(name))
    arm, cols = sim.arm, sim.cols
    step0 = 1234
    ch = sim.source.chunk(step0, 400)
    t = (2 * step0 + np.arange(801)) * sim.dt / 2
    qd, qd1, qd2, qd3, qd4 = sim.trajectory.eval(t)
    phi = sim.phi_r
    model, data = arm.model, arm.data
    F_d = arm.damping
    for g in range(0, 801, 37):
        # Y_d itself, against pinocchio at the half step
        Y = arm.regressor(qd[g], qd1[g], qd2[g])[:, cols]
        np.testing.assert_allclose(ch.Y[g], Y, rtol=0, atol=1e-12 * np.abs(Y).max())
        # Ẏ_d φ_r against d/dt τ_d = ∂τ/∂q q̇_d + ∂τ/∂v q̈_d + M q_d⁽³⁾ + F_d q̈_d (pinocchio RNEA derivatives)
        dq, dv, M = pin.computeRNEADerivatives(model, data, qd[g], qd1[g], qd2[g])
        M = np.triu(M) + np.triu(M, 1).T
        tau_dot = dq @ qd1[g] + dv @ qd2[g] + M @ qd3[g] + F_d * qd2[g]
        np.testing.assert_allclose(ch.Yd[g] @ phi, tau_dot, rtol=0, atol=1e-9 * max(1.0, np.abs(tau_dot).max()))
    # Ÿ_d against a central difference of Ẏ_d φ_r computed from pinocchio (FD error ~ h²)
    h = 1e-4
    for g in (100, 500):
        def taudot(tt):
            q0, q1, q2, q3, _ = sim.trajectory.eval(np.array([tt]))
            dq, dv, M = pin.computeRNEADerivatives(model, data, q0[0], q1[0], q2[0])
            M = np.triu(M) + np.triu(M, 1).T
            return dq @ q1[0] + dv @ q2[0] + M @ q3[0] + F_d * q2[0]
        fd = (taudot(t[g] + h) - taudot(t[g] - h)) / (2 * h)
        np.testing.assert_allclose(ch.Ydd[g] @ phi, fd, rtol=0, atol=1e-6 * max(1.0, np.abs(fd).max()))


def test_chunks_agree_where_they_overlap():
    sim = Simulation(load_preset("two_link"))
    a = sim.source.chunk(0, 300)
    b = sim.source.chunk(300, 300)
    for key in ("qd", "qd1", "Y", "Yd", "Ydd"):
        np.testing.assert_allclose(getattr(a, key)[-1], getattr(b, key)[0], rtol=0, atol=1e-13)
