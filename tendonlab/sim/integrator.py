"""Fixed-step RK4 of the closed loop (plant + controller + truth-only states), compiled.

One call of ``rk4_block`` integrates many steps without returning to Python:
the cost of a small closed loop in Python is interpreter overhead, not arithmetic.
``rk4_block`` and ``closed_loop_rhs`` are compiled per problem size (n, m, p) by
:func:`closed_loop_for`, so that the controller's loops have constant trip counts.

Two state vectors are integrated together:

    xp = [ q (n) | qdot (n) | theta (m) | thetadot (m) | e_f6 (n) | phi_r14 (p) ]
           plant (1)-(3)                                 truth-only diagnostics
    xc = controller states (CtrlLayout): only these, and the measurement, reach the controller.

Logged rows are [plant | xc | truth], the order of :class:`tendonlab.sim.layout.Layout`.

The truth-only states integrate (6) and (14) with the *true* η (which needs q̇);
they exist only to verify (19)-(21) -- the controller never reads them.

Time-only signals (desired trajectory and Y_d, Ẏ_d, Ÿ_d) come precomputed on the
RK4 half-step grid: step ``s`` of a chunk uses grid points 2s, 2s+1, 2s+2.
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import numpy as np
from numba import njit
from tendonlab._jit import HOT

from ..control.kernel import controller_eval_for
from ..model.elastic import tendon_law_scalar
from ..plant import link_accel

# status codes of rk4_block
OK = 0
NONFINITE = 1
ABSURD = 2

# bounds beyond which a state is "absurd" (the arm has long since left any sensible motion)
Q_MAX = 100.0          # [rad]
V_MAX = 1.0e5          # [rad/s] link and rotor speeds
THETA_MAX = 1.0e5      # [rad]
TENSION_MAX = 1.0e7    # [N]


@njit(**HOT)
def measure(xp, n, m, J_j, R_a, law, k1, k3, pull_only, q, theta, f):
    """The measurement the paper allows (A4): q, θ and the tendon tensions f_t(l).

    Copies q and θ out of the plant state and computes the tensions from the elongation
    l = J_j q + R_a θ (3) with the plant's tendon law. Nothing else leaves the plant.
    """
    for i in range(n):
        q[i] = xp[i]
    for r in range(m):
        theta[r] = xp[2 * n + r]
    for r in range(m):
        s = R_a[r] * theta[r]
        for i in range(n):
            s += J_j[r, i] * q[i]
        f[r] = tendon_law_scalar(s, law, k1, k3, pull_only)[0]


@njit(**HOT)
def plant_accel(xp, f, tau_a, n, m, J_j, R_a, J, B,
                rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                v, tauj, qdd, dxp):
    """Plant (1)-(3): writes q̇, q̈, θ̇, θ̈ into dxp[: 2n + 2m] given tensions f and τ_a."""
    for i in range(n):
        v[i] = xp[n + i]
        s = 0.0
        for r in range(m):
            s += J_j[r, i] * f[r]
        tauj[i] = -s                       # (1): right-hand side −J_jᵀ f_t
    link_accel(xp[0:n], v, tauj, rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat, qdd)
    for i in range(n):
        dxp[i] = v[i]
        dxp[n + i] = qdd[i]
    for r in range(m):
        thd = xp[2 * n + m + r]
        dxp[2 * n + r] = thd
        dxp[2 * n + m + r] = (tau_a[r] - B[r] * thd - R_a[r] * f[r]) / J[r]     # (2)


@njit(**HOT)
def check_state(xp, xc, n, m, f):
    for i in range(xp.shape[0]):
        if not np.isfinite(xp[i]):
            return NONFINITE
    for i in range(xc.shape[0]):
        if not np.isfinite(xc[i]):
            return NONFINITE
    for i in range(n):
        if abs(xp[i]) > Q_MAX or abs(xp[n + i]) > V_MAX:
            return ABSURD
    for r in range(m):
        if abs(xp[2 * n + r]) > THETA_MAX or abs(xp[2 * n + m + r]) > V_MAX or abs(f[r]) > TENSION_MAX:
            return ABSURD
    return OK


@njit(**HOT)
def _log(xp, xc, n, m, row_x):
    npl = 2 * n + 2 * m
    nc = xc.shape[0]
    for i in range(npl):
        row_x[i] = xp[i]
    for i in range(nc):
        row_x[npl + i] = xc[i]
    for i in range(xp.shape[0] - npl):
        row_x[npl + nc + i] = xp[npl + i]


class ClosedLoop(NamedTuple):
    """The hot functions of one problem size (see :func:`make_closed_loop`)."""

    n: int
    m: int
    p: int
    controller_eval: Callable
    closed_loop_rhs: Callable
    rk4_block: Callable


def make_closed_loop(n: int, m: int, p: int) -> "ClosedLoop":
    """Compile the closed-loop RHS and the RK4 block for n links, m tendons, p parameters.

    As for the controller (:func:`tendonlab.control.kernel.make_controller_eval`), the sizes
    are compile-time constants of the returned functions. Use :func:`closed_loop_for`.
    """
    controller_eval = controller_eval_for(n, m, p)

    @njit(**HOT)
    def closed_loop_rhs(xp, xc, j,
                        sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                        J_j, R_a, J, B, law, k1, k3, pull_only,
                        rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                        gp, Gam, Gam1, Gam2, P, N, wk,
                        q, theta, f, v, tauj, qdd, tau_a,
                        dxp, dxc, logrow):
        """(dxp, dxc) = f(xp, xc) of the whole closed loop at time-grid index j."""
        measure(xp, n, m, J_j, R_a, law, k1, k3, pull_only, q, theta, f)
        # --- controller: the measurement (q, θ, tensions) and its own states, nothing else --------
        controller_eval(j, sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                        q, theta, f,
                        xc, gp, Gam, Gam1, Gam2, J_j, P, N, R_a,
                        wk, dxc, tau_a, logrow)
        plant_accel(xp, f, tau_a, n, m, J_j, R_a, J, B,
                    rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                    v, tauj, qdd, dxp)
        # --- truth-only: (6) and (14) driven by the true η = ė + α1 e + α2 e_f --------------------
        ot = 2 * n + 2 * m
        a1 = gp[0]
        a2 = gp[1]
        a3 = gp[2]
        k = gp[3]
        for i in range(n):
            e = sig_qd[j, i] - xp[i]
            edot = sig_qd1[j, i] - xp[n + i]
            ef = xc[i] - k * e                           # e_f of the w-filter (19)
            ef6 = xp[ot + i]
            dxp[ot + i] = -a3 * ef6 + a2 * e - k * (edot + a1 * e + a2 * ef6)   # (6)
            qdd[i] = edot + a1 * e + a2 * ef             # reuse qdd as the true η (5)
        for c in range(p):
            s = 0.0
            for i in range(n):
                s += sig_Y[j, i, c] * qdd[i]
            dxp[ot + n + c] = Gam[c] * s                 # (14)

    @njit(**HOT)
    def rk4_block(xp, xc, j0, nsteps, dt,
                  sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                  J_j, R_a, J, B, law, k1, k3, pull_only,
                  rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                  gp, Gam, Gam1, Gam2, P, N, wk,
                  q, theta, f, v, tauj, qdd, tau_a,
                  kp, kc, xps, xcs, logrow, logtmp,
                  log_every, log_phase, log_x, log_c, log_j):
        """Integrate ``nsteps`` RK4 steps of (xp, xc) in place, from time-grid index j0.

        ``kp`` (5, len(xp)) and ``kc`` (5, len(xc)) hold the four stage slopes and the
        candidate new state. Logs [plant | xc | truth] and the controller outputs of every
        step whose index (counted from the start of the run via ``log_phase``) is a multiple
        of ``log_every``. Returns (steps_done, status, rows_logged); on a bad step the state
        is left at the last good one.
        """
        nxp = xp.shape[0]
        nxc = xc.shape[0]
        nlog = 0
        h2 = 0.5 * dt
        for s in range(nsteps):
            j = j0 + 2 * s
            closed_loop_rhs(xp, xc, j, sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                            J_j, R_a, J, B, law, k1, k3, pull_only,
                            rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                            gp, Gam, Gam1, Gam2, P, N, wk, q, theta, f, v, tauj, qdd, tau_a,
                            kp[0], kc[0], logrow)
            if (log_phase + s) % log_every == 0:
                _log(xp, xc, n, m, log_x[nlog])
                for i in range(logrow.shape[0]):
                    log_c[nlog, i] = logrow[i]
                log_j[nlog] = j
                nlog += 1
            for stage in range(1, 4):
                hs = h2
                js = j + 1
                if stage == 3:
                    hs = dt
                    js = j + 2
                for i in range(nxp):
                    xps[i] = xp[i] + hs * kp[stage - 1, i]
                for i in range(nxc):
                    xcs[i] = xc[i] + hs * kc[stage - 1, i]
                closed_loop_rhs(xps, xcs, js,
                                sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                                J_j, R_a, J, B, law, k1, k3, pull_only,
                                rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                                gp, Gam, Gam1, Gam2, P, N, wk, q, theta, f, v, tauj, qdd, tau_a,
                                kp[stage], kc[stage], logtmp)
            c6 = dt / 6.0
            for i in range(nxp):
                kp[4, i] = xp[i] + c6 * (kp[0, i] + 2.0 * kp[1, i] + 2.0 * kp[2, i] + kp[3, i])
            for i in range(nxc):
                kc[4, i] = xc[i] + c6 * (kc[0, i] + 2.0 * kc[1, i] + 2.0 * kc[2, i] + kc[3, i])
            measure(kp[4], n, m, J_j, R_a, law, k1, k3, pull_only, q, theta, f)
            st = check_state(kp[4], kc[4], n, m, f)
            if st != OK:
                return s, st, nlog
            for i in range(nxp):
                xp[i] = kp[4, i]
            for i in range(nxc):
                xc[i] = kc[4, i]
        return nsteps, OK, nlog

    return ClosedLoop(n, m, p, controller_eval, closed_loop_rhs, rk4_block)


@functools.lru_cache(maxsize=None)
def closed_loop_for(n: int, m: int, p: int) -> "ClosedLoop":
    """The compiled closed loop for (n, m, p); built once per size and process, cached on disk."""
    return make_closed_loop(int(n), int(m), int(p))


@njit(**HOT)
def rk4_block_open(xp, nsteps, dt, tau_rows, row_of_step, n, m, J_j, R_a, J, B, law, k1, k3, pull_only,
                   rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                   q, theta, f, v, tauj, qdd, kp, xps, log_every, log_phase, log_x, log_tau):
    """Open-loop RK4 of the plant alone: step s applies tau_rows[row_of_step[s]] (zero-order hold).

    ``xp`` holds the plant part [q | qdot | theta | thetadot] only.
    """
    nxp = xp.shape[0]
    nlog = 0
    for s in range(nsteps):
        tau = tau_rows[row_of_step[s]]
        if (log_phase + s) % log_every == 0:
            for i in range(nxp):
                log_x[nlog, i] = xp[i]
            for r in range(m):
                log_tau[nlog, r] = tau[r]
            nlog += 1
        for stage in range(4):
            if stage == 0:
                for i in range(nxp):
                    xps[i] = xp[i]
            else:
                hs = 0.5 * dt
                if stage == 3:
                    hs = dt
                for i in range(nxp):
                    xps[i] = xp[i] + hs * kp[stage - 1, i]
            measure(xps, n, m, J_j, R_a, law, k1, k3, pull_only, q, theta, f)
            plant_accel(xps, f, tau, n, m, J_j, R_a, J, B,
                        rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
                        v, tauj, qdd, kp[stage])
        c6 = dt / 6.0
        for i in range(nxp):
            kp[4, i] = xp[i] + c6 * (kp[0, i] + 2.0 * kp[1, i] + 2.0 * kp[2, i] + kp[3, i])
        measure(kp[4], n, m, J_j, R_a, law, k1, k3, pull_only, q, theta, f)
        st = OK
        for i in range(nxp):
            if not np.isfinite(kp[4, i]):
                st = NONFINITE
        for i in range(n):
            if abs(kp[4, i]) > Q_MAX or abs(kp[4, n + i]) > V_MAX:
                st = ABSURD
        for r in range(m):
            if abs(f[r]) > TENSION_MAX:
                st = ABSURD
        if st != OK:
            return s, st, nlog
        for i in range(nxp):
            xp[i] = kp[4, i]
    return nsteps, OK, nlog
