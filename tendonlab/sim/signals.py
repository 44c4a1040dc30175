"""Time-only signals on the RK4 half-step grid, computed in chunks.

Everything that depends on time alone is precomputed here, outside the compiled
loop: the desired trajectory q_d, q̇_d, q̈_d and the desired regressor
Y_d(t) = Y(q_d, q̇_d, q̈_d) with its two time derivatives.

Ẏ_d and Ÿ_d are 8th-order central differences in t (derivation §11.2) with a step
h that is a whole multiple of the grid spacing dt/2, so every stencil point is a
grid point and each Y_d is computed once. Pinocchio evaluates Y (about 2 µs a call).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# 8th-order central-difference weights for the first and second derivative, offsets 1..4
_D1 = np.array([4 / 5, -1 / 5, 4 / 105, -1 / 280])
_D2_0 = -205 / 72
_D2 = np.array([8 / 5, -1 / 5, 8 / 315, -1 / 560])

FD_STEP = 0.01   # [s] nominal h of the central differences (derivation §11.2)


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


class SignalSource:
    """Computes chunks of time-only signals for one trajectory and one arm's regressor."""

    def __init__(self, trajectory, arm, cols, dt: float, chunk_steps: int):
        self.trajectory = trajectory
        self.arm = arm
        self.cols = np.asarray(cols)
        self.dt = float(dt)
        self.chunk_steps = int(chunk_steps)
        hg = self.dt / 2.0
        self.hs = max(1, int(round(FD_STEP / hg)))     # stencil step in grid points
        self.h = self.hs * hg

    def times(self, step0: int, nsteps: int) -> np.ndarray:
        return (2 * step0 + np.arange(2 * nsteps + 1)) * (self.dt / 2.0)

    def chunk(self, step0: int, nsteps: int | None = None) -> Chunk:
        nsteps = self.chunk_steps if nsteps is None else nsteps
        hg = self.dt / 2.0
        G = 2 * nsteps + 1
        M = 4 * self.hs
        jj = np.arange(-M, G + M) + 2 * step0
        t_ext = jj * hg
        qd, qd1, qd2, _, _ = self.trajectory.eval(t_ext)
        Yext = regressor_block(self.arm, qd, qd1, qd2, self.cols)
        c = slice(M, M + G)
        Y = Yext[c]
        Yd = np.zeros_like(Y)
        Ydd = _D2_0 * Y
        for k in range(1, 5):
            sp = slice(M + k * self.hs, M + k * self.hs + G)
            sm = slice(M - k * self.hs, M - k * self.hs + G)
            Yd = Yd + _D1[k - 1] * (Yext[sp] - Yext[sm])
            Ydd = Ydd + _D2[k - 1] * (Yext[sp] + Yext[sm])
        Yd /= self.h
        Ydd /= self.h ** 2
        return Chunk(step0=step0, nsteps=nsteps,
                     qd=np.ascontiguousarray(qd[c]), qd1=np.ascontiguousarray(qd1[c]),
                     qd2=np.ascontiguousarray(qd2[c]),
                     Y=np.ascontiguousarray(Y), Yd=np.ascontiguousarray(Yd), Ydd=np.ascontiguousarray(Ydd))
