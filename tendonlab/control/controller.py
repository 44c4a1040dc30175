"""Python face of the compiled controller, for scripts, notebooks and tests."""
from __future__ import annotations

import numpy as np

from . import kernel as K
from .measurement import ControlOutput, Measurement


class Controller:
    """The paper's controller bound to a simulation's gains, routing and time signals.

    ``evaluate(step, meas, xc)`` runs the same compiled function the integrator runs,
    at the time of integration step ``step`` (t = step·dt), from a :class:`Measurement`
    and the controller states ``xc`` alone.
    """

    def __init__(self, sim):
        self._sim = sim
        self.layout = sim.layout.ctrl

    def evaluate(self, step: int, meas: Measurement, xc: np.ndarray) -> ControlOutput:
        if not isinstance(meas, Measurement):
            raise TypeError("the controller takes a Measurement(q, theta, tension) and nothing else")
        s = self._sim
        ch = s.source.chunk(step, 1)
        ws = K.make_workspace(s.n, s.m, s.p)
        dxc = np.zeros(s.layout.nc)
        tau = np.zeros(s.m)
        row = np.zeros(K.log_width(s.m, s.p))
        K.controller_eval_for(s.n, s.m, s.p)(0, ch.qd, ch.qd1, ch.qd2, ch.Y, ch.Yd, ch.Ydd,
                                               np.ascontiguousarray(meas.q, float),
                                               np.ascontiguousarray(meas.theta, float),
                                               np.ascontiguousarray(meas.tension, float),
                                               np.ascontiguousarray(xc, float), s.gp, s.Gam, s.Gam1, s.Gam2,
                                               s.J_j, s.P, s.N, s.R_a, ws, dxc, tau, row)
        c = s._split_row(row)
        return ControlOutput(tau_a=tau, dxc=dxc, eta_f=c["eta_f"].copy(), eta_L=c["eta_L"].copy(),
                             u_L=c["u_L"].copy(), f_d=c["f_d"].copy(), K_f=float(c["K_f"]),
                             K_L=float(c["K_L"]), phi_r_hat=c["phi_r_hat"].copy())
