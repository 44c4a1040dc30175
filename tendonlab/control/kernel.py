"""The paper's complete controller as one numba-compiled function.

Everything here follows ``derivation.md`` beside this file; equation numbers like
(41) are the paper's, [D7.1] the derivation's sections.

The controller sees only what the paper lets it measure. ``controller_eval``
(built by :func:`make_controller_eval`) takes exactly

* the time-only signals at one grid point (the desired trajectory and the
  desired regressor with its two time derivatives),
* the measurement ``q`` [rad], ``theta`` [rad], ``tension`` [N],
* its own states ``xc`` and its gains / known constants,

and nothing else: no velocity, no true parameter. (The integrator builds the
measurement from the plant state; ground truth only goes to diagnostics.)
``tests/test_kernel.py`` checks that signature, so a leak cannot creep in.

Speed: the cost of a small controller in Python is interpreter overhead, so the
whole evaluation -- u_L (41) together with its 1 + n + m directional
derivatives by the chain rule [D7.1] -- is written out in loops over tiny
arrays, with all scratch space in one preallocated array (:func:`make_workspace`).
It is compiled once per problem size (:func:`controller_eval_for`): with n, m
and p known to the compiler, the loops unroll and the code runs 3x faster than
with the sizes read from the arrays. The numpy oracle in ``reference.py``
computes the same quantities by complex step; the tests compare the two.
"""
from __future__ import annotations

from collections import namedtuple
import functools
import math

import numpy as np
from numba import njit
from tendonlab._jit import HOT

from ..model.elastic import tendon_law_scalar, tension_to_elongation

# ---------------------------------------------------------------------------------------
# Packing of the gains and known constants into one float64 array ``gp``.
GAIN_NAMES = (
    "alpha1", "alpha2", "alpha3", "k", "Ks", "kf", "kL",
    "kn1", "kn2", "kn3", "kn4", "kn5", "kn6", "kf1", "kf2", "Jbar",
)
G_ALPHA1, G_ALPHA2, G_ALPHA3, G_K, G_KS, G_KF, G_KL = 0, 1, 2, 3, 4, 5, 6
G_KN1, G_KN2, G_KN3, G_KN4, G_KN5, G_KN6, G_KF1, G_KF2, G_JBAR = 7, 8, 9, 10, 11, 12, 13, 14, 15
G_LAMBDA0, G_BETA, G_PRETENSION, G_LAW, G_K1, G_K3 = 16, 17, 18, 19, 20, 21
N_GP = 22

PRETENSION_CODES = {"none": 0, "constant": 1, "smooth": 2}

# Number of logged controller outputs per sample besides phi_r_hat (p) -- see controller_eval.
# log row: tau_a (m), eta_f (m), eta_L (m), u_L (m), f_d (m), K_f, K_L, phi_r_hat (p)


def log_width(m: int, p: int) -> int:
    return 5 * m + 2 + p


class CtrlLayout(namedtuple("CtrlLayout", "n m p w c Ia Ib phi1 phi2 eps0 eps1 eps2 v0 size")):
    """Offsets of the controller states inside its state vector ``xc``.

    w   (n)   velocity-free filter state w = e_f + k e, (19)-(20)
    c   (p)   constant of the implementable adaptive law (21): phi_r_hat = c + Γ(Ia + Y_dᵀe − Ib)
    Ia  (p)   ∫ Y_dᵀ(α1 e + α2 e_f) dt               (21)
    Ib  (p)   ∫ Ẏ_dᵀ e dt                             (21, corrected sign)
    phi1 (2m) phi_1_hat = [Ĵ; B̂]                      (44)
    phi2 (2m) phi_2_hat ≈ [1/J; B/J]                  (50)
    eps0, eps1, eps2, v0 (2m each)  the linear filters (27)
    """

    @classmethod
    def make(cls, n: int, m: int, p: int) -> "CtrlLayout":
        o = 0
        offs = {}
        for name, size in (("w", n), ("c", p), ("Ia", p), ("Ib", p), ("phi1", 2 * m), ("phi2", 2 * m),
                           ("eps0", 2 * m), ("eps1", 2 * m), ("eps2", 2 * m), ("v0", 2 * m)):
            offs[name] = o
            o += size
        return cls(n=n, m=m, p=p, size=o, **offs)


# Scratch space: ONE flat float64 array. (Reading 50 arrays out of a tuple costs ~40 ns
# each per call in numba -- more than the arithmetic -- so all scratch lives in one array.)
_WK_FIELDS = (
    # name, size as a function of (n, m, p, nd)
    ("e", "n"), ("ef", "n"), ("qk", "n"), ("dw", "n"), ("l", "m"), ("f", "m"), ("fp", "m"), ("fpp", "m"),
    ("phr", "p"), ("g", "n"), ("gk", "n"), ("H", "n*n"), ("Pg", "m"), ("Phi", "m"), ("D", "m*n"),
    ("cD", "n"), ("pi", "m"), ("st", "m"), ("eta_f", "m"), ("a", "m"), ("b", "m"), ("Om1", "m*n"),
    ("lam", "m"), ("inner", "m"), ("uL", "m"), ("dph1", "2*m"),
    ("de", "n"), ("def", "n"), ("dqk", "n"), ("dg", "n"), ("dgk", "n"), ("dH", "n*n"), ("dPg", "m"),
    ("dPhi", "m"), ("dcD", "n"), ("dpi", "m"), ("dl", "m"), ("dfp", "m"),
    ("deta_f", "m"), ("da", "m"), ("db", "m"),
    ("duL", "nd*m"), ("Om3", "m*n"), ("Om4", "m*m"), ("W2", "2*m*m"),
    ("HYd", "n*n"), ("sA", "m"), ("Om1J", "m"),
)


def workspace_offsets(n: int, m: int, p: int) -> dict[str, int]:
    """Offset of every ``_WK_FIELDS`` entry in the flat workspace, plus ``"size"``."""
    nd = 1 + n + m
    out, o = {}, 0
    for name, sz in _WK_FIELDS:
        out[name] = o
        o += eval(sz, {}, dict(n=n, m=m, p=p, nd=nd))
    out["size"] = o
    return out


def workspace_size(n: int, m: int, p: int) -> int:
    return workspace_offsets(n, m, p)["size"]


def make_workspace(n: int, m: int, p: int) -> np.ndarray:
    """Preallocated scratch for :func:`controller_eval` (never allocate in the loop)."""
    return np.zeros(workspace_size(n, m, p))


# ---------------------------------------------------------------------------------------
def make_controller_eval(n: int, m: int, p: int):
    """Compile :func:`controller_eval` for n links, m tendons and p link parameters.

    The sizes are compile-time constants of the returned function (closure variables,
    frozen by numba): every loop below then has a known trip count of 1 to 9, which LLVM
    unrolls, and every workspace offset is a constant. Measured on the default preset
    (n, m, p = 2, 3, 9), one evaluation takes 0.47 µs against 1.45 µs with the sizes read
    from the arrays' shapes. Use :func:`controller_eval_for`, which caches one per size.
    """
    if min(n, m, p) < 1:
        raise ValueError(f"sizes must be positive, got n={n}, m={m}, p={p}")

    # Offsets into xc and wk: constants of the compiled function, from the one layout each.
    cl = CtrlLayout.make(n, m, p)
    o_w, o_c, o_Ia, o_Ib, o_p1 = cl.w, cl.c, cl.Ia, cl.Ib, cl.phi1
    o_p2, o_e0, o_e1, o_e2, o_v0 = cl.phi2, cl.eps0, cl.eps1, cl.eps2, cl.v0
    NXC = cl.size
    wo = workspace_offsets(n, m, p)
    WK_SIZE = wo["size"]
    W_e = wo["e"]
    W_ef = wo["ef"]
    W_qk = wo["qk"]
    W_dw = wo["dw"]
    W_l = wo["l"]
    W_f = wo["f"]
    W_fp = wo["fp"]
    W_fpp = wo["fpp"]
    W_phr = wo["phr"]
    W_g = wo["g"]
    W_gk = wo["gk"]
    W_H = wo["H"]
    W_Pg = wo["Pg"]
    W_Phi = wo["Phi"]
    W_D = wo["D"]
    W_cD = wo["cD"]
    W_pi = wo["pi"]
    W_st = wo["st"]
    W_etaf = wo["eta_f"]
    W_a = wo["a"]
    W_b = wo["b"]
    W_Om1 = wo["Om1"]
    W_lam = wo["lam"]
    W_inner = wo["inner"]
    W_uL = wo["uL"]
    W_dph1 = wo["dph1"]
    W_de = wo["de"]
    W_def = wo["def"]
    W_dqk = wo["dqk"]
    W_dg = wo["dg"]
    W_dgk = wo["dgk"]
    W_dH = wo["dH"]
    W_dPg = wo["dPg"]
    W_dPhi = wo["dPhi"]
    W_dcD = wo["dcD"]
    W_dpi = wo["dpi"]
    W_dl = wo["dl"]
    W_dfp = wo["dfp"]
    W_detaf = wo["deta_f"]
    W_da = wo["da"]
    W_db = wo["db"]
    W_duL = wo["duL"]
    W_Om3 = wo["Om3"]
    W_Om4 = wo["Om4"]
    W_W2 = wo["W2"]
    W_HYd = wo["HYd"]
    W_sA = wo["sA"]
    W_Om1J = wo["Om1J"]

    @njit(**HOT)
    def controller_eval(j, sig_qd, sig_qd1, sig_qd2, sig_Y, sig_Yd, sig_Ydd,
                        q, theta, tension,
                        xc, gp, Gam, Gam1, Gam2, J_j, P, N, R_a,
                        wk, dxc, tau, logrow):
        """Evaluate the controller at time-grid index ``j``.

        Inputs (measurement only): link positions ``q`` (n) [rad], actuator positions
        ``theta`` (m) [rad], tendon tensions ``tension`` (m) [N]. ``xc`` are the
        controller's own states (layout :class:`CtrlLayout`); ``sig_*`` the time-only
        signals q_d, q̇_d, q̈_d, Y_d, Ẏ_d, Ÿ_d on the half-step grid; ``gp`` the packed
        gains; Γ, Γ1, Γ2 diagonals; J_j, P = [J_jᵀ]⁺, N, R_a the known routing.

        Outputs: ``tau`` (m) actuator torques τ_a (48) [N m]; ``dxc`` the time
        derivative of the controller states; ``logrow`` signals for display
        (τ_a, η_f, η_L, u_L, f_d, K_f, K_L, φ̂_r). ``wk`` is scratch.
        """
        if wk.shape[0] < WK_SIZE:
            raise ValueError("controller workspace too small")
        # the sizes are compiled in and nothing is bounds-checked: refuse other arrays
        if (q.shape[0] != n or theta.shape[0] != m or tension.shape[0] != m or Gam.shape[0] != p
                or xc.shape[0] < NXC or sig_Y.shape[1] != n or sig_Y.shape[2] != p):
            raise ValueError("controller_eval: array sizes differ from the (n, m, p) it was compiled for")

        a1 = gp[G_ALPHA1]
        a2 = gp[G_ALPHA2]
        a3 = gp[G_ALPHA3]
        k = gp[G_K]
        Ks = gp[G_KS]
        kf1 = gp[G_KF1]
        kf2 = gp[G_KF2]
        Jbar2 = gp[G_JBAR] * gp[G_JBAR]
        kn2J = gp[G_KN2] * Jbar2
        kn3J = gp[G_KN3] * Jbar2
        mode = int(gp[G_PRETENSION])
        law = int(gp[G_LAW])
        k1 = gp[G_K1]
        k3 = gp[G_K3]
        lam0 = gp[G_LAMBDA0]
        beta = gp[G_BETA]

        # --- link side: (4), (19), [D2.1]; φ̂_r by the implementable law (21) ----------------
        for i in range(n):
            wk[W_e + i] = sig_qd[j, i] - q[i]
            wk[W_ef + i] = xc[o_w + i] - k * wk[W_e + i]
            wk[W_qk + i] = sig_qd1[j, i] + a1 * wk[W_e + i] + a2 * wk[W_ef + i]
        for c in range(p):
            s = 0.0
            for i in range(n):
                s += sig_Y[j, i, c] * wk[W_e + i]
            wk[W_phr + c] = xc[o_c + c] + Gam[c] * (xc[o_Ia + c] + s - xc[o_Ib + c])

        # --- tendon elongation from the measured tension (f_t is known and increasing, A4) --
        for r in range(m):
            lr = tension_to_elongation(tension[r], law, k1, k3)
            fr, fpr, fppr = tendon_law_scalar(lr, law, k1, k3, False)
            wk[W_l + r] = lr
            wk[W_f + r] = fr
            wk[W_fp + r] = fpr
            wk[W_fpp + r] = fppr

        # --- step 1: g (braces of (13)), g_k and H [D6.1] ---------------------------------
        for i in range(n):
            s1 = 0.0
            s2 = 0.0
            for c in range(p):
                s1 += sig_Y[j, i, c] * wk[W_phr + c]
                s2 += sig_Yd[j, i, c] * wk[W_phr + c]
            e_i = wk[W_e + i]
            ef_i = wk[W_ef + i]
            wk[W_g + i] = -s1 + k * Ks * ef_i - Ks * e_i
            wk[W_gk + i] = -s2 + k * Ks * (a2 * e_i - a3 * ef_i) + Ks * (a1 * e_i + a2 * ef_i)
        # H = Y_d Γ Y_dᵀ + (k²+1) Ks I, and HYd = Ẏ_d Γ Y_dᵀ (for the η- and time directions)
        for i in range(n):
            for i2 in range(n):
                s = 0.0
                sd = 0.0
                for c in range(p):
                    gy = Gam[c] * sig_Y[j, i2, c]
                    s += sig_Y[j, i, c] * gy
                    sd += sig_Yd[j, i, c] * gy
                wk[W_H + i * n + i2] = s
                wk[W_HYd + i * n + i2] = sd
            wk[W_H + i * n + i] += (k * k + 1.0) * Ks

        # --- f_d = Φ(g) (13) with the null-space pretension [D4] ----------------------------
        for r in range(m):
            s = 0.0
            for i in range(n):
                s += P[r, i] * wk[W_g + i]
            wk[W_Pg + r] = s
        if mode == 2:
            smax = -1e300
            for r in range(m):
                sr = -wk[W_Pg + r] / N[r]
                wk[W_st + r] = sr
                if sr > smax:
                    smax = sr
            Z = 0.0
            for r in range(m):
                wk[W_pi + r] = math.exp(beta * (wk[W_st + r] - smax))
                Z += wk[W_pi + r]
            for r in range(m):
                wk[W_pi + r] /= Z
            lam = lam0 + smax + math.log(Z) / beta
            for i in range(n):
                s = 0.0
                for r in range(m):
                    s += wk[W_pi + r] / N[r] * P[r, i]
                wk[W_cD + i] = s
            for r in range(m):
                wk[W_Phi + r] = wk[W_Pg + r] + N[r] * lam
                for i in range(n):
                    wk[W_D + r * n + i] = P[r, i] - N[r] * wk[W_cD + i]
        else:
            for r in range(m):
                wk[W_Phi + r] = wk[W_Pg + r] + (lam0 * N[r] if mode == 1 else 0.0)
                for i in range(n):
                    wk[W_D + r * n + i] = P[r, i]

        # --- step 2: η_f (11), a, b (37), Ω1 (38), K_f (43), u_L (41) -----------------------
        om1sq = 0.0
        fra2 = 0.0
        jj2 = 0.0
        for r in range(m):
            fpr = wk[W_fp + r]
            wk[W_etaf + r] = wk[W_f + r] - wk[W_Phi + r]
            s = 0.0
            s2 = 0.0
            for i in range(n):
                s += J_j[r, i] * wk[W_qk + i]
                s2 += wk[W_D + r * n + i] * wk[W_gk + i]
            sA = s + R_a[r] * xc[o_e0 + m + r]                    # (J_j q̇_k + R_a ε02)_r
            wk[W_sA + r] = sA
            wk[W_a + r] = fpr * sA - s2
            wk[W_b + r] = -fpr * R_a[r] * (xc[o_e1 + m + r] + theta[r])
            om1j = 0.0
            for i in range(n):
                s3 = 0.0
                for i2 in range(n):
                    s3 += wk[W_D + r * n + i2] * wk[W_H + i2 * n + i]
                om = fpr * J_j[r, i] - s3
                wk[W_Om1 + r * n + i] = om
                om1sq += om * om
                om1j += om * J_j[r, i]
                jj2 += J_j[r, i] * J_j[r, i]
            wk[W_Om1J + r] = om1j
            fra2 += (fpr * R_a[r]) ** 2
        Kf = gp[G_KF] + kn2J * om1sq + kn3J * fra2 + gp[G_KN4] * jj2
        for r in range(m):
            lr = 1.0 / (wk[W_fp + r] * R_a[r])                       # Λ (42)
            wk[W_lam + r] = lr
            inner = Kf * wk[W_etaf + r] + xc[o_p1 + r] * wk[W_a + r] + xc[o_p1 + m + r] * wk[W_b + r]
            wk[W_inner + r] = inner
            wk[W_uL + r] = -lr * inner + R_a[r] * xc[o_e2 + m + r]

        # --- controller-state derivatives that u̇_L needs ------------------------------------
        for i in range(n):                                             # ẇ (20)
            wk[W_dw + i] = (a2 - k * a1) * wk[W_e + i] - (a3 + k * a2) * wk[W_ef + i]
        for r in range(m):                                             # φ̂̇1 = Γ1 W1ᵀ η_f (44)
            wk[W_dph1 + r] = Gam1[r] * wk[W_a + r] * wk[W_etaf + r]
            wk[W_dph1 + m + r] = Gam1[m + r] * wk[W_b + r] * wk[W_etaf + r]

        # --- directional derivatives of u_L [D7.1] ------------------------------------------------
        # d = 0: the known direction (t, and the measurable parts of every state derivative);
        # d = 1..n: per unit η_i (q̇ ∋ −e_i, φ̂̇_r ∋ Γ Y_dᵀ e_i); d = n+1..n+m: per unit θ̇_j.
        # The η- and θ-directions have most seeds zero; their chain rule is written out for that.
        for d in range(1 + n):
            ieta = d - 1
            # seeds -> δe, δe_f, δq̇_k, δl, δg, δg_k
            if d == 0:
                for i in range(n):
                    dei = sig_qd1[j, i] - wk[W_qk + i]            # δq = q̇_k
                    wk[W_de + i] = dei
                    wk[W_def + i] = wk[W_dw + i] - k * dei
                    wk[W_dqk + i] = sig_qd2[j, i] + a1 * dei + a2 * wk[W_def + i]
                for r in range(m):
                    wk[W_dl + r] = wk[W_sA + r]                   # J_j q̇_k + R_a ε02
                for i in range(n):
                    s1 = 0.0
                    s2 = 0.0
                    for c in range(p):
                        s1 += sig_Yd[j, i, c] * wk[W_phr + c]
                        s2 += sig_Ydd[j, i, c] * wk[W_phr + c]
                    dei = wk[W_de + i]
                    defi = wk[W_def + i]
                    wk[W_dg + i] = -s1 + k * Ks * defi - Ks * dei
                    wk[W_dgk + i] = -s2 + k * Ks * (a2 * dei - a3 * defi) + Ks * (a1 * dei + a2 * defi)
                for i in range(n):                                # δH = Ẏ Γ Yᵀ + Y Γ Ẏᵀ
                    for i2 in range(n):
                        wk[W_dH + i * n + i2] = wk[W_HYd + i * n + i2] + wk[W_HYd + i2 * n + i]
            else:
                # δe = e_i, δe_f = −k e_i; δg = −H e_i; δg_k = −Ẏ Γ Yᵀ e_i + c_gk e_i
                cgk = k * Ks * (a2 + a3 * k) + Ks * (a1 - a2 * k)
                for i in range(n):
                    dei = 1.0 if i == ieta else 0.0
                    wk[W_de + i] = dei
                    wk[W_def + i] = -k * dei
                    wk[W_dqk + i] = (a1 - a2 * k) * dei
                    wk[W_dg + i] = -wk[W_H + i * n + ieta]
                    wk[W_dgk + i] = -wk[W_HYd + i * n + ieta] + cgk * dei
                for r in range(m):
                    wk[W_dl + r] = -J_j[r, ieta]
            # δΦ = D δg and δD [D4.1]
            for r in range(m):
                s = 0.0
                for i in range(n):
                    s += P[r, i] * wk[W_dg + i]
                wk[W_dPg + r] = s
            if mode == 2:
                pds = 0.0
                for r in range(m):
                    dsr = -wk[W_dPg + r] / N[r]              # δs
                    wk[W_st + r] = dsr
                    pds += wk[W_pi + r] * dsr
                for r in range(m):
                    pir = wk[W_pi + r]
                    wk[W_dpi + r] = beta * (pir * wk[W_st + r] - pir * pds)
                    wk[W_dPhi + r] = wk[W_dPg + r] + N[r] * pds     # δλ = πᵀδs
                for i in range(n):
                    s = 0.0
                    for r in range(m):
                        s += wk[W_dpi + r] / N[r] * P[r, i]
                    wk[W_dcD + i] = s
            else:
                for r in range(m):
                    wk[W_dPhi + r] = wk[W_dPg + r]
            # tendon law, a, b, Ω1, K_f
            dKf = 0.0
            for r in range(m):
                fpr = wk[W_fp + r]
                dfpr = wk[W_fpp + r] * wk[W_dl + r]
                wk[W_dfp + r] = dfpr
                wk[W_detaf + r] = fpr * wk[W_dl + r] - wk[W_dPhi + r]
                if d == 0:
                    de02 = -kf2 * xc[o_e0 + r] + kf2 * theta[r]     # ε̇02 (27)
                    de12 = -kf2 * xc[o_e1 + r]                      # ε̇12
                    dth = xc[o_e0 + m + r]                          # known part of θ̇ (31)
                else:
                    de02 = 0.0
                    de12 = 0.0
                    dth = 0.0
                ds = 0.0
                sdg = 0.0
                for i in range(n):
                    ds += J_j[r, i] * wk[W_dqk + i]
                    sdg += wk[W_D + r * n + i] * wk[W_dgk + i]
                if mode == 2:                                   # δD = −N δcᵀ
                    for i in range(n):
                        sdg -= N[r] * wk[W_dcD + i] * wk[W_gk + i]
                wk[W_da + r] = dfpr * wk[W_sA + r] + fpr * (ds + R_a[r] * de02) - sdg
                wk[W_db + r] = -R_a[r] * (dfpr * (xc[o_e1 + m + r] + theta[r]) + fpr * (de12 + dth))
                for i in range(n):
                    s3 = 0.0
                    for i2 in range(n):
                        if mode == 2:
                            s3 -= N[r] * wk[W_dcD + i2] * wk[W_H + i2 * n + i]
                        if d == 0:
                            s3 += wk[W_D + r * n + i2] * wk[W_dH + i2 * n + i]
                    dom = dfpr * J_j[r, i] - s3
                    dKf += 2.0 * kn2J * wk[W_Om1 + r * n + i] * dom
                dKf += 2.0 * kn3J * fpr * dfpr * R_a[r] * R_a[r]
            for r in range(m):
                if d == 0:
                    dJh = wk[W_dph1 + r]
                    dBh = wk[W_dph1 + m + r]
                    de22 = -kf2 * xc[o_e2 + r] + wk[W_f + r]         # ε̇22 (27)
                else:
                    dJh = 0.0
                    dBh = 0.0
                    de22 = 0.0
                dinner = (dKf * wk[W_etaf + r] + Kf * wk[W_detaf + r] + dJh * wk[W_a + r]
                          + xc[o_p1 + r] * wk[W_da + r] + dBh * wk[W_b + r] + xc[o_p1 + m + r] * wk[W_db + r])
                lr = wk[W_lam + r]
                dlam = -lr * lr * R_a[r] * wk[W_dfp + r]
                wk[W_duL + d * m + r] = -dlam * wk[W_inner + r] - lr * dinner + R_a[r] * de22
        # θ-directions: only tendon jt's elongation moves (δl = R_a e_jt), so δg = δΦ = δD = 0
        for jt in range(m):
            d = 1 + n + jt
            fpj = wk[W_fp + jt]
            dfp = wk[W_fpp + jt] * R_a[jt]
            dKf = 2.0 * kn2J * wk[W_Om1J + jt] * dfp + 2.0 * kn3J * fpj * dfp * R_a[jt] * R_a[jt]
            for r in range(m):
                wk[W_duL + d * m + r] = -wk[W_lam + r] * dKf * wk[W_etaf + r]
            detaf = fpj * R_a[jt]
            da = dfp * wk[W_sA + jt]
            db = -R_a[jt] * (dfp * (xc[o_e1 + m + jt] + theta[jt]) + fpj)
            lj = wk[W_lam + jt]
            dlam = -lj * lj * R_a[jt] * dfp
            wk[W_duL + d * m + jt] += (-dlam * wk[W_inner + jt]
                                       - lj * (Kf * detaf + xc[o_p1 + jt] * da + xc[o_p1 + m + jt] * db))

        # --- step 3: Ω2, Ω3, Ω4, W2 (47), τ_a (48), K_L (49) -------------------------------
        om3sq = 0.0
        om4sq = 0.0
        for r in range(m):
            for i in range(n):
                v3 = -wk[W_duL + (1 + i) * m + r]
                wk[W_Om3 + r * n + i] = v3
                om3sq += v3 * v3
            for c in range(m):
                v4 = -wk[W_duL + (1 + n + c) * m + r]
                wk[W_Om4 + r * m + c] = v4
                om4sq += v4 * v4
        for r in range(m):
            for c in range(m):
                v4 = wk[W_Om4 + r * m + c]
                wk[W_W2 + r * 2 * m + c] = v4 * (xc[o_v0 + m + c] - R_a[c] * xc[o_e2 + m + c])     # W2 = Ω4 Θ
                wk[W_W2 + r * 2 * m + m + c] = -v4 * (xc[o_e1 + m + c] + theta[c])
        KL = gp[G_KL] + gp[G_KN5] * om3sq + gp[G_KN6] * om4sq
        for r in range(m):
            etaL = xc[o_v0 + m + r] - wk[W_uL + r]                     # (39)
            Om2 = -kf2 * xc[o_v0 + r] - wk[W_duL + r]
            s = 0.0
            for c in range(2 * m):
                s += wk[W_W2 + r * 2 * m + c] * xc[o_p2 + c]
            tau[r] = -KL * etaL - Om2 - s - wk[W_fp + r] * R_a[r] * wk[W_etaf + r]
            logrow[2 * m + r] = etaL

        # --- state derivatives ---------------------------------------------------------------
        for i in range(n):
            dxc[o_w + i] = wk[W_dw + i]
        for c in range(p):
            s1 = 0.0
            s2 = 0.0
            for i in range(n):
                s1 += sig_Y[j, i, c] * (a1 * wk[W_e + i] + a2 * wk[W_ef + i])
                s2 += sig_Yd[j, i, c] * wk[W_e + i]
            dxc[o_c + c] = 0.0
            dxc[o_Ia + c] = s1                                    # (21): ∫ Y_dᵀ(α1 e + α2 e_f)
            dxc[o_Ib + c] = s2                                    # (21): ∫ Ẏ_dᵀ e
        for c in range(2 * m):
            dxc[o_p1 + c] = wk[W_dph1 + c]
            s = 0.0
            for r in range(m):
                s += wk[W_W2 + r * 2 * m + c] * logrow[2 * m + r]
            dxc[o_p2 + c] = Gam2[c] * s                           # (50): Γ2 W2ᵀ η_L
        for r in range(m):
            # (27): ε̇ = A0 ε + input, A0 = [[-kf1 I, I], [-kf2 I, 0]]
            dxc[o_e0 + r] = -kf1 * xc[o_e0 + r] + xc[o_e0 + m + r] + kf1 * theta[r]
            dxc[o_e0 + m + r] = -kf2 * xc[o_e0 + r] + kf2 * theta[r]
            dxc[o_e1 + r] = -kf1 * xc[o_e1 + r] + xc[o_e1 + m + r] + theta[r]
            dxc[o_e1 + m + r] = -kf2 * xc[o_e1 + r]
            dxc[o_e2 + r] = -kf1 * xc[o_e2 + r] + xc[o_e2 + m + r]
            dxc[o_e2 + m + r] = -kf2 * xc[o_e2 + r] + wk[W_f + r]
            dxc[o_v0 + r] = -kf1 * xc[o_v0 + r] + xc[o_v0 + m + r]
            dxc[o_v0 + m + r] = -kf2 * xc[o_v0 + r] + tau[r]

        # --- log row: τ_a, η_f, η_L (above), u_L, f_d, K_f, K_L, φ̂_r ----------------------------
        for r in range(m):
            logrow[r] = tau[r]
            logrow[m + r] = wk[W_etaf + r]
            logrow[3 * m + r] = wk[W_uL + r]
            logrow[4 * m + r] = wk[W_Phi + r]
        logrow[5 * m] = Kf
        logrow[5 * m + 1] = KL
        for c in range(p):
            logrow[5 * m + 2 + c] = wk[W_phr + c]

    return controller_eval


@functools.lru_cache(maxsize=None)
def controller_eval_for(n: int, m: int, p: int):
    """The compiled controller for (n, m, p); built once per size and process, cached on disk."""
    return make_controller_eval(int(n), int(m), int(p))
