"""Time-only signals on the RK4 half-step grid, computed in chunks.

Everything that depends on time alone is precomputed here, outside the compiled
loop: the desired trajectory q_d, q̇_d, q̈_d (analytic) and the desired regressor
Y_d(t) = Y(q_d, q̇_d, q̈_d) with its two time derivatives.

Pinocchio evaluates Y (about 2.5 µs a call). Calling it at every half step would
cost more than the whole compiled closed loop at small dt, so Y_d is evaluated on a
coarse grid of spacing H ≈ 1 ms (a whole multiple of dt/2) and the half-step values
come from the degree-9 Lagrange polynomial through the 10 coarse points around each
coarse interval; Ẏ_d and Ÿ_d are that polynomial's derivatives. Y_d is a smooth
function of t (sinusoids, or C⁴ smoothsteps), so the interpolation error is far
below round-off for H·(frequency) ≪ 1 -- ``tests/test_signals.py`` checks Y_d
against pinocchio at the half steps, Ẏ_dφ_r against pinocchio's RNEA derivatives
(d/dt of the desired torque) and Ÿ_d against finite differences. Within a coarse
interval Ẏ_d is the exact derivative of the Y_d used, so the implementable law
(21) stays equal to ∫(14).
"""
from __future__ import annotations

from dataclasses import dataclass
import threading

import numpy as np
from numba import njit
from tendonlab._jit import HOT

COARSE_STEP = 1e-3          # [s] nominal spacing of the pinocchio evaluations of Y_d
_NODES = np.arange(-4, 6)   # stencil of coarse points around the interval [0, 1)


def lagrange_weights(K: int):
    """Weights (3, K, 10) of value, 1st and 2nd derivative at u = r/K, r = 0..K-1.

    Units: per coarse spacing (divide by H and H² for the derivatives).
    """
    W = np.zeros((3, K, len(_NODES)))
    u = np.arange(K) / K
    for s_, xs in enumerate(_NODES):
        others = np.delete(_NODES, s_)
        c = np.poly(others) / np.prod(xs - others)          # coefficients of L_s(u)
        for d in range(3):
            W[d, :, s_] = np.polyval(np.polyder(c, d) if d else c, u)
    return W


@dataclass
class Chunk:
    """Signals for steps [step0, step0 + nsteps] on the grid t = (2*step0 + j) * dt/2."""

    step0: int
    nsteps: int
    qd: np.ndarray      # (G, n)
    qd1: np.ndarray     # (G, n)
    qd2: np.ndarray     # (G, n)
    Y: np.ndarray       # (G, n, p)  reduced regressor columns
    Yd: np.ndarray      # (G, n, p)
    Ydd: np.ndarray     # (G, n, p)


def regressor_block(arm, Q, V, A, cols) -> np.ndarray:
    """The kept columns of Y = [pinocchio joint-torque regressor, diag(q̇)] at N states.

    The hot loop does nothing but call pinocchio (≈2 µs a call); the friction columns
    diag(q̇) are filled vectorised afterwards.
    """
    import pinocchio as pin
    n = arm.n
    N = Q.shape[0]
    full = np.empty((N, n, 10 * n))
    model, data = arm.nominal_model, arm.nominal_data
    reg = pin.computeJointTorqueRegressor
    for k in range(N):
        full[k] = reg(model, data, Q[k], V[k], A[k])
    out = np.zeros((N, n, len(cols)))
    for jc, c in enumerate(cols):
        if c < 10 * n:
            out[:, :, jc] = full[:, :, c]
        else:
            out[:, c - 10 * n, jc] = V[:, c - 10 * n]
    return out


@njit(**HOT)
def _interpolate(Yc, W, c0, r, cmin, H, Y, Yd, Ydd):
    """Y, Ẏ, Ÿ at half steps from coarse values Yc via the Lagrange weights W (3, K, 10)."""
    G = Y.shape[0]
    n = Y.shape[1]
    p = Y.shape[2]
    ns = W.shape[2]
    iH = 1.0 / H
    iH2 = iH * iH
    for g in range(G):
        base = c0[g] - cmin - 4
        rg = r[g]
        for i in range(n):
            for c in range(p):
                a0 = 0.0
                a1 = 0.0
                a2 = 0.0
                for s in range(ns):
                    y = Yc[base + s, i, c]
                    a0 += W[0, rg, s] * y
                    a1 += W[1, rg, s] * y
                    a2 += W[2, rg, s] * y
                Y[g, i, c] = a0
                Yd[g, i, c] = a1 * iH
                Ydd[g, i, c] = a2 * iH2


class SignalSource:
    """Computes chunks of time-only signals for one trajectory and one arm's regressor."""

    def __init__(self, trajectory, arm, cols, dt: float, chunk_steps: int):
        self.trajectory = trajectory
        self.arm = arm
        self.cols = np.asarray(cols)
        self.dt = float(dt)
        self.chunk_steps = int(chunk_steps)
        hg = self.dt / 2.0
        self.K = max(1, int(round(COARSE_STEP / hg)))  # half steps per coarse interval
        self.H = self.K * hg                             # coarse spacing [s]
        self.W = lagrange_weights(self.K)
        self._lock = threading.Lock()        # pinocchio's Data is not thread-safe

    def times(self, step0: int, nsteps: int) -> np.ndarray:
        return (2 * step0 + np.arange(2 * nsteps + 1)) * (self.dt / 2.0)

    def chunk(self, step0: int, nsteps: int | None = None) -> Chunk:
        nsteps = self.chunk_steps if nsteps is None else nsteps
        hg = self.dt / 2.0
        G = 2 * nsteps + 1
        j = 2 * step0 + np.arange(G)                       # absolute half-step index
        c0 = j // self.K                                   # coarse interval of each half step
        r = j - c0 * self.K                                # position inside it
        cmin, cmax = c0[0] - 4, c0[-1] + 5
        tc = np.arange(cmin, cmax + 1) * self.H
        qc, qc1, qc2, _, _ = self.trajectory.eval(tc)
        with self._lock:
            Yc = regressor_block(self.arm, qc, qc1, qc2, self.cols)  # (Nc, n, p)
        shape = (G,) + Yc.shape[1:]
        Y, Yd, Ydd = np.empty(shape), np.empty(shape), np.empty(shape)
        _interpolate(Yc, self.W, c0, r, cmin, self.H, Y, Yd, Ydd)
        qd, qd1, qd2, _, _ = self.trajectory.eval(j * hg)
        return Chunk(step0=step0, nsteps=nsteps,
                     qd=np.ascontiguousarray(qd), qd1=np.ascontiguousarray(qd1),
                     qd2=np.ascontiguousarray(qd2),
                     Y=np.ascontiguousarray(Y), Yd=np.ascontiguousarray(Yd), Ydd=np.ascontiguousarray(Ydd))
