"""The plant, eqs. (1)-(3), compiled with numba, and a small Python wrapper for checks.

    M(q) qdd + C(q, qd) qd + F_d qd + G(q) = -J_j^T f_t(l)        (1)
    J thdd + B thd + R_a f_t(l) = tau_a                              (2)
    l = J_j q + R_a theta          (constant J_j, l0 = 0)            (3)

J, B, R_a are diagonal (given as length-m vectors). f_t acts elementwise
(:mod:`tendonlab.model.elastic`).

:func:`link_accel` solves (1) for qdd for a serial revolute chain given by the arrays of
:meth:`tendonlab.model.arm.Arm.chain`: recursive Newton-Euler (qdd = 0) for the bias
C qd + G, the composite-rigid-body algorithm for M, then a Cholesky solve. Everything is written
with scalar loops over 3-vectors and uses only the scratch arrays ``work_vec``/``work_mat``,
so a call allocates nothing. Pinocchio's aba is the reference in the tests.
All kernels use error_model="numpy": a zero division gives inf/nan instead of raising (no
exception paths; the integrator's divergence check sees the nan).

Frames: body i is expressed in joint frame i; ^{i-1}R_i = rot[i] Rot(axis[i], q_i), the
origin of frame i is trans[i] in frame i-1 (a revolute joint does not move its origin).
"""
from __future__ import annotations

import numba
from tendonlab._jit import HOT
import numpy as np

from tendonlab.model.elastic import law_params, tendon_energy, tendon_law, tendon_law_scalar

# slots of ChainArrays.work_vec[i] (3-vectors): 0..2 rows of ^{i-1}R_i, then:
_W = 3  # angular velocity of body i [rad/s]
_WD = 4  # angular acceleration (qdd = 0) [rad/s^2]
_A = 5  # linear acceleration of the origin of frame i, incl. -g (qdd = 0) [m/s^2]
_F = 6  # force transmitted by joint i (bias) [N]
_N = 7  # moment about origin i transmitted by joint i (bias) [N m]
_HC = 8  # first moment of mass of the composite body i..n-1 about origin i [kg m]
_IC = 9  # 9..11: rows of the composite rotational inertia about origin i [kg m^2]
# ChainArrays.work_mat (n, n + 2): [:, :n] M(q), then its Cholesky factor; [:, n] rhs, then qdd;
# [:, n + 1] mass of the composite body i..n-1 [kg].


@numba.njit(**HOT)
def link_accel(q, v, tau, rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat, out_qdd):
    """qdd (n,) into out_qdd from M(q) qdd = tau - C(q, v) v - G(q) - F_d v, eq. (1) with tau given.

    q, v, tau: (n,) [rad, rad/s, N m]. rot .. work_mat: the fields of ChainArrays, in that order.
    ``tau`` and ``out_qdd`` may be the same array. No allocation.
    """
    n = q.shape[0]
    W = work_vec
    # ---------------- forward pass: rotations, velocities, bias accelerations (qdd = 0)
    for i in range(n):
        sx = axis[i, 0]
        sy = axis[i, 1]
        sz = axis[i, 2]
        c = np.cos(q[i])
        s = np.sin(q[i])
        t = 1.0 - c
        # Rodrigues: Rj = c E + s [axis]x + t axis axis^T
        j00 = c + t * sx * sx
        j01 = t * sx * sy - s * sz
        j02 = t * sx * sz + s * sy
        j10 = t * sx * sy + s * sz
        j11 = c + t * sy * sy
        j12 = t * sy * sz - s * sx
        j20 = t * sx * sz - s * sy
        j21 = t * sy * sz + s * sx
        j22 = c + t * sz * sz
        for r in range(3):
            p0 = rot[i, r, 0]
            p1 = rot[i, r, 1]
            p2 = rot[i, r, 2]
            W[i, r, 0] = p0 * j00 + p1 * j10 + p2 * j20
            W[i, r, 1] = p0 * j01 + p1 * j11 + p2 * j21
            W[i, r, 2] = p0 * j02 + p1 * j12 + p2 * j22
        px = trans[i, 0]
        py = trans[i, 1]
        pz = trans[i, 2]
        if i == 0:
            wx = 0.0
            wy = 0.0
            wz = 0.0
            # base acceleration -g accounts for gravity
            ax = -gravity[0]
            ay = -gravity[1]
            az = -gravity[2]
        else:
            wx = W[i - 1, _W, 0]
            wy = W[i - 1, _W, 1]
            wz = W[i - 1, _W, 2]
            dx = W[i - 1, _WD, 0]
            dy = W[i - 1, _WD, 1]
            dz = W[i - 1, _WD, 2]
            # w x p and w x (w x p), wd x p
            cx = wy * pz - wz * py
            cy = wz * px - wx * pz
            cz = wx * py - wy * px
            ax = W[i - 1, _A, 0] + (dy * pz - dz * py) + (wy * cz - wz * cy)
            ay = W[i - 1, _A, 1] + (dz * px - dx * pz) + (wz * cx - wx * cz)
            az = W[i - 1, _A, 2] + (dx * py - dy * px) + (wx * cy - wy * cx)
        # transform to frame i: x_i = R^T x_{i-1}
        for k in range(3):
            W[i, _A, k] = W[i, 0, k] * ax + W[i, 1, k] * ay + W[i, 2, k] * az
        if i == 0:
            wpx = 0.0
            wpy = 0.0
            wpz = 0.0
            W[i, _WD, 0] = 0.0
            W[i, _WD, 1] = 0.0
            W[i, _WD, 2] = 0.0
        else:
            wpx = W[i, 0, 0] * wx + W[i, 1, 0] * wy + W[i, 2, 0] * wz
            wpy = W[i, 0, 1] * wx + W[i, 1, 1] * wy + W[i, 2, 1] * wz
            wpz = W[i, 0, 2] * wx + W[i, 1, 2] * wy + W[i, 2, 2] * wz
            dx = W[i - 1, _WD, 0]
            dy = W[i - 1, _WD, 1]
            dz = W[i - 1, _WD, 2]
            ux = sx * v[i]
            uy = sy * v[i]
            uz = sz * v[i]
            # wd_i = R^T wd_{i-1} + (R^T w_{i-1}) x (axis qd_i)
            W[i, _WD, 0] = W[i, 0, 0] * dx + W[i, 1, 0] * dy + W[i, 2, 0] * dz + (wpy * uz - wpz * uy)
            W[i, _WD, 1] = W[i, 0, 1] * dx + W[i, 1, 1] * dy + W[i, 2, 1] * dz + (wpz * ux - wpx * uz)
            W[i, _WD, 2] = W[i, 0, 2] * dx + W[i, 1, 2] * dy + W[i, 2, 2] * dz + (wpx * uy - wpy * ux)
        W[i, _W, 0] = wpx + sx * v[i]
        W[i, _W, 1] = wpy + sy * v[i]
        W[i, _W, 2] = wpz + sz * v[i]

    # ---------------- backward pass: bias forces (RNEA) and composite inertias + M (CRBA)
    M = work_mat
    for i in range(n - 1, -1, -1):
        m = mass[i]
        cx = com[i, 0]
        cy = com[i, 1]
        cz = com[i, 2]
        wx = W[i, _W, 0]
        wy = W[i, _W, 1]
        wz = W[i, _W, 2]
        dx = W[i, _WD, 0]
        dy = W[i, _WD, 1]
        dz = W[i, _WD, 2]
        # acceleration of the com: a + wd x c + w x (w x c)
        ex = wy * cz - wz * cy
        ey = wz * cx - wx * cz
        ez = wx * cy - wy * cx
        Fx = m * (W[i, _A, 0] + (dy * cz - dz * cy) + (wy * ez - wz * ey))
        Fy = m * (W[i, _A, 1] + (dz * cx - dx * cz) + (wz * ex - wx * ez))
        Fz = m * (W[i, _A, 2] + (dx * cy - dy * cx) + (wx * ey - wy * ex))
        # moment about the com: I wd + w x (I w)
        Iwx = inertia[i, 0, 0] * wx + inertia[i, 0, 1] * wy + inertia[i, 0, 2] * wz
        Iwy = inertia[i, 1, 0] * wx + inertia[i, 1, 1] * wy + inertia[i, 1, 2] * wz
        Iwz = inertia[i, 2, 0] * wx + inertia[i, 2, 1] * wy + inertia[i, 2, 2] * wz
        Nx = inertia[i, 0, 0] * dx + inertia[i, 0, 1] * dy + inertia[i, 0, 2] * dz + (wy * Iwz - wz * Iwy)
        Ny = inertia[i, 1, 0] * dx + inertia[i, 1, 1] * dy + inertia[i, 1, 2] * dz + (wz * Iwx - wx * Iwz)
        Nz = inertia[i, 2, 0] * dx + inertia[i, 2, 1] * dy + inertia[i, 2, 2] * dz + (wx * Iwy - wy * Iwx)
        # moment about origin i: N + c x F
        Nx += cy * Fz - cz * Fy
        Ny += cz * Fx - cx * Fz
        Nz += cx * Fy - cy * Fx
        # own composite: mass, first moment, inertia about origin i
        mc = m
        hx = m * cx
        hy = m * cy
        hz = m * cz
        cc = cx * cx + cy * cy + cz * cz
        W[i, _IC, 0] = inertia[i, 0, 0] + m * (cc - cx * cx)
        W[i, _IC, 1] = inertia[i, 0, 1] - m * cx * cy
        W[i, _IC, 2] = inertia[i, 0, 2] - m * cx * cz
        W[i, _IC + 1, 0] = inertia[i, 1, 0] - m * cy * cx
        W[i, _IC + 1, 1] = inertia[i, 1, 1] + m * (cc - cy * cy)
        W[i, _IC + 1, 2] = inertia[i, 1, 2] - m * cy * cz
        W[i, _IC + 2, 0] = inertia[i, 2, 0] - m * cz * cx
        W[i, _IC + 2, 1] = inertia[i, 2, 1] - m * cz * cy
        W[i, _IC + 2, 2] = inertia[i, 2, 2] + m * (cc - cz * cz)
        if i < n - 1:
            j = i + 1
            px = trans[j, 0]
            py = trans[j, 1]
            pz = trans[j, 2]
            # child's transmitted force and moment, rotated into frame i: R f, R n + p x (R f)
            fx = W[j, 0, 0] * W[j, _F, 0] + W[j, 0, 1] * W[j, _F, 1] + W[j, 0, 2] * W[j, _F, 2]
            fy = W[j, 1, 0] * W[j, _F, 0] + W[j, 1, 1] * W[j, _F, 1] + W[j, 1, 2] * W[j, _F, 2]
            fz = W[j, 2, 0] * W[j, _F, 0] + W[j, 2, 1] * W[j, _F, 1] + W[j, 2, 2] * W[j, _F, 2]
            gx = W[j, 0, 0] * W[j, _N, 0] + W[j, 0, 1] * W[j, _N, 1] + W[j, 0, 2] * W[j, _N, 2]
            gy = W[j, 1, 0] * W[j, _N, 0] + W[j, 1, 1] * W[j, _N, 1] + W[j, 1, 2] * W[j, _N, 2]
            gz = W[j, 2, 0] * W[j, _N, 0] + W[j, 2, 1] * W[j, _N, 1] + W[j, 2, 2] * W[j, _N, 2]
            Fx += fx
            Fy += fy
            Fz += fz
            Nx += gx + (py * fz - pz * fy)
            Ny += gy + (pz * fx - px * fz)
            Nz += gz + (px * fy - py * fx)
            # child's composite body in frame i, about origin i
            mj = M[j, n + 1]
            qx = W[j, 0, 0] * W[j, _HC, 0] + W[j, 0, 1] * W[j, _HC, 1] + W[j, 0, 2] * W[j, _HC, 2]
            qy = W[j, 1, 0] * W[j, _HC, 0] + W[j, 1, 1] * W[j, _HC, 1] + W[j, 1, 2] * W[j, _HC, 2]
            qz = W[j, 2, 0] * W[j, _HC, 0] + W[j, 2, 1] * W[j, _HC, 1] + W[j, 2, 2] * W[j, _HC, 2]
            mc += mj
            hx += qx + mj * px
            hy += qy + mj * py
            hz += qz + mj * pz
            pp = px * px + py * py + pz * pz
            ph = px * qx + py * qy + pz * qz
            # R Ic_j R^T (symmetric): T = Ic_j R^T, then the upper triangle of R T
            a00 = W[j, _IC, 0]
            a01 = W[j, _IC, 1]
            a02 = W[j, _IC, 2]
            a11 = W[j, _IC + 1, 1]
            a12 = W[j, _IC + 1, 2]
            a22 = W[j, _IC + 2, 2]
            r00 = W[j, 0, 0]
            r01 = W[j, 0, 1]
            r02 = W[j, 0, 2]
            r10 = W[j, 1, 0]
            r11 = W[j, 1, 1]
            r12 = W[j, 1, 2]
            r20 = W[j, 2, 0]
            r21 = W[j, 2, 1]
            r22 = W[j, 2, 2]
            t00 = a00 * r00 + a01 * r01 + a02 * r02
            t01 = a00 * r10 + a01 * r11 + a02 * r12
            t02 = a00 * r20 + a01 * r21 + a02 * r22
            t10 = a01 * r00 + a11 * r01 + a12 * r02
            t11 = a01 * r10 + a11 * r11 + a12 * r12
            t12 = a01 * r20 + a11 * r21 + a12 * r22
            t20 = a02 * r00 + a12 * r01 + a22 * r02
            t21 = a02 * r10 + a12 * r11 + a22 * r12
            t22 = a02 * r20 + a12 * r21 + a22 * r22
            # parallel-axis shift from origin j (at p, first moment q about p) to origin i:
            # I_i += R Ic_j R^T + mj (|p|^2 E - p p^T) + 2 (p.q) E - p q^T - q p^T
            d = mj * pp + 2.0 * ph
            b00 = r00 * t00 + r01 * t10 + r02 * t20 + d - mj * px * px - 2.0 * px * qx
            b11 = r10 * t01 + r11 * t11 + r12 * t21 + d - mj * py * py - 2.0 * py * qy
            b22 = r20 * t02 + r21 * t12 + r22 * t22 + d - mj * pz * pz - 2.0 * pz * qz
            b01 = r00 * t01 + r01 * t11 + r02 * t21 - mj * px * py - px * qy - qx * py
            b02 = r00 * t02 + r01 * t12 + r02 * t22 - mj * px * pz - px * qz - qx * pz
            b12 = r10 * t02 + r11 * t12 + r12 * t22 - mj * py * pz - py * qz - qy * pz
            W[i, _IC, 0] += b00
            W[i, _IC, 1] += b01
            W[i, _IC, 2] += b02
            W[i, _IC + 1, 0] += b01
            W[i, _IC + 1, 1] += b11
            W[i, _IC + 1, 2] += b12
            W[i, _IC + 2, 0] += b02
            W[i, _IC + 2, 1] += b12
            W[i, _IC + 2, 2] += b22
        W[i, _F, 0] = Fx
        W[i, _F, 1] = Fy
        W[i, _F, 2] = Fz
        W[i, _N, 0] = Nx
        W[i, _N, 1] = Ny
        W[i, _N, 2] = Nz
        M[i, n + 1] = mc
        W[i, _HC, 0] = hx
        W[i, _HC, 1] = hy
        W[i, _HC, 2] = hz
        sx = axis[i, 0]
        sy = axis[i, 1]
        sz = axis[i, 2]
        # rhs b_i = tau_i - (C v + G)_i - F_d,i v_i, with (C v + G)_i = s_i . n_i
        M[i, n] = tau[i] - (sx * Nx + sy * Ny + sz * Nz) - damping[i] * v[i]
        # CRBA column i: unit acceleration of joint i moves the composite body i..n-1:
        # f = s x h, n = Ic s about origin i; then carried to the parents k < i.
        fx = sy * hz - sz * hy
        fy = sz * hx - sx * hz
        fz = sx * hy - sy * hx
        gx = W[i, _IC + 0, 0] * sx + W[i, _IC + 0, 1] * sy + W[i, _IC + 0, 2] * sz
        gy = W[i, _IC + 1, 0] * sx + W[i, _IC + 1, 1] * sy + W[i, _IC + 1, 2] * sz
        gz = W[i, _IC + 2, 0] * sx + W[i, _IC + 2, 1] * sy + W[i, _IC + 2, 2] * sz
        M[i, i] = sx * gx + sy * gy + sz * gz
        for k in range(i - 1, -1, -1):
            j = k + 1
            px = trans[j, 0]
            py = trans[j, 1]
            pz = trans[j, 2]
            ux = W[j, 0, 0] * fx + W[j, 0, 1] * fy + W[j, 0, 2] * fz
            uy = W[j, 1, 0] * fx + W[j, 1, 1] * fy + W[j, 1, 2] * fz
            uz = W[j, 2, 0] * fx + W[j, 2, 1] * fy + W[j, 2, 2] * fz
            tx = W[j, 0, 0] * gx + W[j, 0, 1] * gy + W[j, 0, 2] * gz + (py * uz - pz * uy)
            ty = W[j, 1, 0] * gx + W[j, 1, 1] * gy + W[j, 1, 2] * gz + (pz * ux - px * uz)
            tz = W[j, 2, 0] * gx + W[j, 2, 1] * gy + W[j, 2, 2] * gz + (px * uy - py * ux)
            fx = ux
            fy = uy
            fz = uz
            gx = tx
            gy = ty
            gz = tz
            M[k, i] = axis[k, 0] * gx + axis[k, 1] * gy + axis[k, 2] * gz
            M[i, k] = M[k, i]

    # ---------------- Cholesky M = L L^T in place (lower triangle), then solve for qdd
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        d = np.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, n):
            acc = M[i, j]
            for k in range(j):
                acc -= M[i, k] * M[j, k]
            M[i, j] = acc / d
    for i in range(n):  # L y = b (y overwrites b)
        acc = M[i, n]
        for k in range(i):
            acc -= M[i, k] * M[k, n]
        M[i, n] = acc / M[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        acc = M[i, n]
        for k in range(i + 1, n):
            acc -= M[k, i] * M[k, n]
        M[i, n] = acc / M[i, i]
    for i in range(n):
        out_qdd[i] = M[i, n]


@numba.njit(**HOT)
def plant_rhs(q, v, theta, thetad, tau_a, J_j, R_a, J, B, law_code, k1, k3, pull_only,
              rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat,
              out_qd, out_qdd, out_thd, out_thdd, out_tension):
    """Right-hand side of eqs. (1)-(3) for x = (q, qd, theta, thetad) and the actuator torques tau_a.

    q, v (n,); theta, thetad, tau_a (m,) [rad, rad/s, N m]; J_j (m, n) [m]; R_a [m], J [kg m^2],
    B [N m s] (m,) diagonals; law_code, k1, k3, pull_only: :func:`tendonlab.model.elastic.law_params`;
    rot .. work_mat: ChainArrays fields. Outputs: out_qd = qd, out_qdd = qdd, out_thd = thetad,
    out_thdd = thetadd, out_tension = f_t(l) [N]. No allocation.
    """
    n = q.shape[0]
    m = theta.shape[0]
    for i in range(m):
        l = R_a[i] * theta[i]
        for j in range(n):
            l += J_j[i, j] * q[j]
        f, fp, fpp = tendon_law_scalar(l, law_code, k1, k3, pull_only)  # eq. (3) -> f_t(l)
        out_tension[i] = f
        out_thdd[i] = (tau_a[i] - B[i] * thetad[i] - R_a[i] * f) / J[i]  # eq. (2)
        out_thd[i] = thetad[i]
    for j in range(n):  # tau = -J_j^T f_t, eq. (1); out_qdd doubles as tau
        acc = 0.0
        for i in range(m):
            acc -= J_j[i, j] * out_tension[i]
        out_qdd[j] = acc
        out_qd[j] = v[j]
    link_accel(q, v, out_qdd, rot, trans, axis, mass, com, inertia, gravity, damping, work_vec, work_mat, out_qdd)


def _vec(x, m, name):
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(m, float(a))
    if a.shape != (m,):
        raise ValueError(f"{name} must be a scalar or have length m = {m}, got shape {a.shape}")
    return np.ascontiguousarray(a)


class Plant:
    """Eqs. (1)-(3) around :func:`plant_rhs`, for checks and plotting (not for the hot loop).

    State x = [q (n), qd (n), theta (m), thetad (m)].
    arm: :class:`tendonlab.model.arm.Arm` (its true ``model``); J_j (m, n) [m]; R_a, J, B: length m or
    scalars; elasticity: object with law, K, k1, k3, pull_only (the preset's Elasticity).
    """

    def __init__(self, arm, J_j, R_a, J, B, elasticity):
        self.arm = arm
        self.J_j = np.ascontiguousarray(np.asarray(J_j, dtype=float))
        self.m, n = self.J_j.shape
        if n != arm.n:
            raise ValueError(f"J_j has {n} columns, the arm has n = {arm.n} joints")
        self.n = n
        self.R_a = _vec(R_a, self.m, "R_a")
        self.J = _vec(J, self.m, "J")
        self.B = _vec(B, self.m, "B")
        self.law_code, self.k1, self.k3, self.pull_only = law_params(elasticity)
        self.chain = arm.chain()

    def split(self, x):
        """(q, qd, theta, thetad) views of x."""
        x = np.asarray(x, dtype=float)
        n, m = self.n, self.m
        return x[:n], x[n : 2 * n], x[2 * n : 2 * n + m], x[2 * n + m : 2 * n + 2 * m]

    def elongation(self, x) -> np.ndarray:
        """l = J_j q + R_a theta (m,) [m], eq. (3)."""
        q, _, theta, _ = self.split(x)
        return self.J_j @ q + self.R_a * theta

    def _call(self, x, tau_a):
        q, v, theta, thetad = (np.ascontiguousarray(a) for a in self.split(x))
        tau_a = _vec(tau_a, self.m, "tau_a")
        dx = np.empty(2 * self.n + 2 * self.m)
        n, m = self.n, self.m
        tension = np.empty(m)
        qd, qdd, thd, thdd = np.empty(n), np.empty(n), np.empty(m), np.empty(m)
        plant_rhs(q, v, theta, thetad, tau_a, self.J_j, self.R_a, self.J, self.B,
                  self.law_code, self.k1, self.k3, self.pull_only, *self.chain,
                  qd, qdd, thd, thdd, tension)
        dx[:n], dx[n : 2 * n], dx[2 * n : 2 * n + m], dx[2 * n + m :] = qd, qdd, thd, thdd
        return dx, tension

    def rhs(self, x, tau_a) -> np.ndarray:
        """dx/dt (2n + 2m,) of eqs. (1)-(3)."""
        return self._call(x, tau_a)[0]

    def tension(self, x) -> np.ndarray:
        """f_t(l) (m,) [N]."""
        l = self.elongation(x)
        f, fp, fpp = np.empty_like(l), np.empty_like(l), np.empty_like(l)
        tendon_law(l, self.law_code, self.k1, self.k3, self.pull_only, f, fp, fpp)
        return f

    def energy(self, x) -> float:
        """Total energy [J]: link kinetic + gravity + rotor kinetic 1/2 thd^T J thd + tendon sum int_0^l f."""
        q, v, _, thetad = self.split(x)
        return (
            self.arm.kinetic_energy(q, v)
            + self.arm.potential_energy(q)
            + 0.5 * float(np.sum(self.J * thetad**2))
            + tendon_energy(self.elongation(x), self.law_code, self.k1, self.k3, self.pull_only)
        )

    def power_in(self, x, tau_a) -> float:
        """Actuator power tau_a . thetad [W]."""
        return float(np.dot(_vec(tau_a, self.m, "tau_a"), self.split(x)[3]))

    def dissipation(self, x) -> float:
        """Dissipated power qd^T F_d qd + thd^T B thd [W]."""
        _, v, _, thetad = self.split(x)
        return float(np.sum(self.arm.damping * v**2) + np.sum(self.B * thetad**2))
