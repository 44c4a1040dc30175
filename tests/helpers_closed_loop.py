"""Shared glue between a Simulation's state and the numpy oracle (tendonlab.control.reference)."""
from __future__ import annotations

import numpy as np

from tendonlab.control import reference as ref
from tendonlab.control.measurement import Measurement
from tendonlab.model.elastic import tension_to_elongation_many


def ref_params(sim) -> ref.RefParams:
    g = sim.gains
    pr = sim.preset.pretension
    return ref.RefParams.make(
        sim.J_j, sim.R_a, N=sim.N if pr.mode != "none" else None,
        law_code=sim.law, k1=sim.k1, k3=sim.k3, pretension=pr.mode, lambda0=pr.lambda0, beta=pr.beta,
        alpha1=g["alpha1"], alpha2=g["alpha2"], alpha3=g["alpha3"], k=g["k"], Ks=g["Ks"], kf=g["kf"],
        kn2=g["kn2"], kn3=g["kn3"], kn4=g["kn4"], Jbar=g["Jbar"], Gamma=sim.Gam.copy(), Gamma1=sim.Gam1.copy(),
        kf1=g["kf1"], kf2=g["kf2"], kL=g["kL"], kn5=g["kn5"], kn6=g["kn6"], Gamma2=sim.Gam2.copy())


def ref_time(sim, step: int) -> ref.RefTime:
    ch = sim.source.chunk(step, 1)
    return ref.RefTime(q_d=ch.qd[0], qd_d=ch.qd1[0], qdd_d=ch.qd2[0], Y_d=ch.Y[0], Yd_dot=ch.Yd[0],
                       Yd_ddot=ch.Ydd[0])


def measurement(sim, x) -> Measurement:
    """What the sensors would read at the full state x (Layout order)."""
    L = sim.layout
    return Measurement(q=L.q(x).copy(), theta=L.theta(x).copy(), tension=sim.tensions(x[None, :])[0])


def ctrl_states(sim, x) -> dict:
    """The controller states of x by name, φ̂_r by (21) from them, in numpy."""
    L, cl, n, m, p = sim.layout, sim.layout.ctrl, sim.n, sim.m, sim.p
    xc = x[L.oc:L.ot]
    part = lambda o, k: xc[o:o + k].copy()
    return dict(xc=xc.copy(), w=part(cl.w, n), c=part(cl.c, p), Ia=part(cl.Ia, p), Ib=part(cl.Ib, p),
                phi1=part(cl.phi1, 2 * m), phi2=part(cl.phi2, 2 * m), eps0=part(cl.eps0, 2 * m),
                eps1=part(cl.eps1, 2 * m), eps2=part(cl.eps2, 2 * m), v0=part(cl.v0, 2 * m))


def oracle_at(sim, step: int, x) -> tuple[dict, dict, ref.RefTime, ref.RefParams]:
    """The oracle's controller at (t = step·dt, x): returns (oracle dict, states, tsig, prm)."""
    prm = ref_params(sim)
    tsig = ref_time(sim, step)
    meas = measurement(sim, x)
    st = ctrl_states(sim, x)
    l = np.zeros(sim.m)
    tension_to_elongation_many(np.ascontiguousarray(meas.tension), sim.law, sim.k1, sim.k3, l)
    e = tsig.q_d - meas.q
    phi_r_hat = st["c"] + sim.Gam * (st["Ia"] + tsig.Y_d.T @ e - st["Ib"])        # (21)
    out = ref.udot_L_parts(tsig, meas.q, meas.theta, l, st["w"], phi_r_hat, st["phi1"], st["eps0"],
                           st["eps1"], st["eps2"], st["v0"], prm, phi_2_hat=st["phi2"])
    out["phi_r_hat"] = phi_r_hat
    out["l"] = l
    return out, st, tsig, prm
