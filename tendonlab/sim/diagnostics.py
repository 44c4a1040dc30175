"""Ground truth for diagnostics only: η, r̃, V (59), (65), (69), (71), gain conditions.

Nothing here is visible to the controller; it reads the full plant state
(velocities, true parameters) to judge what the controller does.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

RK4_IMAG_LIMIT = 2.828   # RK4 is stable on the imaginary axis for |λ|dt < 2√2


@dataclass(frozen=True)
class Condition:
    """One gain condition: ``holds`` is True, False or None (cannot be certified)."""

    name: str
    text: str
    holds: bool | None
    detail: str


def P0_block(kf1: float, kf2: float) -> np.ndarray:
    """P0 of (66) for one tendon: A0ᵀP0 + P0A0 = −I with A0 = [[−kf1, 1], [−kf2, 0]].

    A0 of (26) is block-structured with multiples of I_m, so the 2m×2m P0 is this
    2×2 matrix ⊗ I_m.
    """
    A0 = np.array([[-kf1, 1.0], [-kf2, 0.0]])
    return solve_continuous_lyapunov(A0.T, -np.eye(2))


def ground_truth(sim, X, C, T) -> dict:
    """η, e_f, r̃ (29)-(30), θ̇ estimates (31) at logged rows."""
    L = sim.layout
    g = sim.gains
    n, m = sim.n, sim.m
    qd, qd1, _, _, _ = sim.trajectory.eval(T) if len(T) else (np.zeros((0, n)),) * 5
    q, qdot = L.q(X), L.qdot(X)
    e = qd - q
    edot = qd1 - qdot
    ef = L.w(X) - g["k"] * e
    eta = edot + g["alpha1"] * e + g["alpha2"] * ef                      # (5)
    th, thd = L.theta(X), L.thetadot(X)
    E0, E1, E2, V0 = (L.filt(X, nm) for nm in ("eps0", "eps1", "eps2", "v0"))
    J, B, Ra = sim.J, sim.B, sim.R_a
    r1 = th
    r2 = thd + B / J * th                                                   # (23)
    rt1 = r1 - E0[..., :m] + (B * E1[..., :m] + Ra * E2[..., :m] - V0[..., :m]) / J   # (30)
    rt2 = r2 - E0[..., m:] + (B * E1[..., m:] + Ra * E2[..., m:] - V0[..., m:]) / J
    Theta_a = V0[..., m:] - Ra * E2[..., m:]
    Theta_b = -(E1[..., m:] + th)
    ph2 = L.phi2(X)
    thd_hat = E0[..., m:] + ph2[..., :m] * Theta_a + ph2[..., m:] * Theta_b      # (31) with φ̂2, no r̃2
    thd_31 = E0[..., m:] + Theta_a / J + B / J * Theta_b                            # (31) with true J, B, no r̃2
    return dict(eta=eta, e_f=ef, qdot=qdot, thetadot=thd, r_tilde=np.concatenate([rt1, rt2], axis=-1),
                thetadot_hat=thd_hat, thetadot_31=thd_31)


def lyapunov(sim, X, C, T, truth=None) -> dict:
    """V = V1 + V2 + V3 of (59), (65), (69), (71) at logged rows."""
    truth = ground_truth(sim, X, C, T) if truth is None else truth
    L = sim.layout
    g = sim.gains
    ad = sim.adaptation
    m = sim.m
    c = sim._split_row(C)
    eta, ef = truth["eta"], truth["e_f"]
    q = L.q(X)
    qd = sim.trajectory.eval(T)[0] if len(T) else np.zeros((0, sim.n))
    e = qd - q
    Meta = np.array([eta[i] @ sim.arm.mass_matrix(q[i]) @ eta[i] for i in range(len(T))])
    inv = (lambda gam: (1.0 / gam) if (gam > 0 and not ad["frozen"]) else math.nan)
    pt_r = sim.phi_r - c["phi_r_hat"]
    pt_1 = sim.phi_1 - L.phi1(X)
    pt_2 = sim.phi_2 - L.phi2(X)
    V1 = (0.5 * Meta + 0.5 * g["Ks"] * ((e ** 2).sum(-1) + (ef ** 2).sum(-1))
          + 0.5 * inv(ad["Gamma"]) * (pt_r ** 2).sum(-1))
    P0 = P0_block(g["kf1"], g["kf2"])
    rt = truth["r_tilde"]
    r1, r2 = rt[..., :m], rt[..., m:]
    V2 = (P0[0, 0] * r1 ** 2 + 2 * P0[0, 1] * r1 * r2 + P0[1, 1] * r2 ** 2).sum(-1)
    V3 = (0.5 * (sim.J * c["eta_f"] ** 2).sum(-1) + 0.5 * (c["eta_L"] ** 2).sum(-1)
          + 0.5 * inv(ad["Gamma1"]) * (pt_1 ** 2).sum(-1) + 0.5 * inv(ad["Gamma2"]) * (pt_2 ** 2).sum(-1))
    return dict(V=V1 + V2 + V3, V1=V1, V2=V2, V3=V3)


def diagnostics(sim, X, C, T) -> dict:
    truth = ground_truth(sim, X, C, T)
    out = dict(truth)
    out.update(lyapunov(sim, X, C, T, truth))
    L = sim.layout
    c = sim._split_row(C)
    out["phi_r_err"] = sim.phi_r - c["phi_r_hat"]
    out["phi_1_err"] = sim.phi_1 - L.phi1(X)
    out["phi_2_err"] = sim.phi_2 - L.phi2(X)
    out["e_f6"] = L.e_f6(X)
    out["phi_r14"] = L.phi_r14(X)
    return out


# ---------------------------------------------------------------------------------------------
def fast_mode(sim, K_f: float, K_L: float, fp=None):
    """Eigenvalues of the (η_f, η_L) pair of (45), (51) per tendon, frozen coefficients.

    J η̇_f = −K_f η_f + F'R_a η_L,  η̇_L = −K_L η_L − F'R_a η_f. Their product is at least
    (F'R_a)²/J whatever the gains, so |λ| ≥ F'R_a/√J (derivation §11.1).
    """
    fp = np.full(sim.m, sim.k1) if fp is None else fp
    lams = []
    for i in range(sim.m):
        c = fp[i] * sim.R_a[i]
        A = np.array([[-K_f / sim.J[i], c / sim.J[i]], [-c, -K_L]])
        lams.extend(np.linalg.eigvals(A))
    lams = np.array(lams)
    bound = float(np.max(fp * sim.R_a / np.sqrt(sim.J)))
    return lams, bound


def rk4_amplification(z: complex) -> float:
    """|R(z)| of classical RK4, R(z) = 1 + z + z²/2 + z³/6 + z⁴/24; stable for |R| ≤ 1."""
    return float(abs(1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24))


def dt_check(sim, K_f: float, K_L: float, fp=None) -> Condition:
    """Is dt inside RK4's stability region for the fast (η_f, η_L) mode (derivation §11)?"""
    lams, bound = fast_mode(sim, K_f, K_L, fp)
    i = int(np.argmax(np.abs(lams)))
    lmax = float(np.abs(lams[i]))
    R = max(rk4_amplification(lam * sim.dt) for lam in lams)
    holds = R < 0.98
    detail = (f"fast (η_f, η_L) mode |λ| = {lmax:.4g} rad/s (≥ f_t'R_a/√J = {bound:.4g}); |λ|·dt = "
              f"{lmax * sim.dt:.3g}, RK4 |R(λdt)| = {R:.3f} (unstable above 1)")
    return Condition("dt vs fast mode", "RK4 stable for the fast mode: |R(λ dt)| < 1", holds, detail)


def mass_bounds(sim, samples: int = 64):
    """m1, m2 of M(q): min/max eigenvalue over configurations sampled along q_d ± 0.5 rad."""
    rng = np.random.default_rng(1)
    T = np.linspace(0, max(sim.preset.duration, 1.0), samples)
    Q = sim.trajectory.eval(T)[0] + rng.uniform(-0.5, 0.5, (samples, sim.n))
    ev = np.array([np.linalg.eigvalsh(sim.arm.mass_matrix(q)) for q in Q])
    return float(ev.min()), float(ev.max())


def gain_conditions(sim) -> list[Condition]:
    """The corrected gain conditions of derivation §8.2, with their numbers."""
    g = sim.gains
    out = []
    q = lambda x: 1.0 / (4.0 * g[x])
    s_all = sum(q(f"kn{i}") for i in range(2, 7))
    s_r2 = q("kn3") + q("kn6")
    s_eta = q("kn2") + q("kn4") + q("kn5")
    out.append(Condition("r̃₂ terms", "1 > 1/(4kn3) + 1/(4kn6)", s_r2 < 1.0,
                         f"1/(4kn3) + 1/(4kn6) = {s_r2:.4g}"))
    out.append(Condition("k_f, k_L", "k_f > 0, k_L > 0", g["kf"] > 0 and g["kL"] > 0,
                         f"k_f = {g['kf']:.4g}, k_L = {g['kL']:.4g}"))
    gmax = min(g["alpha2"], g["alpha1"] * g["Ks"], g["alpha3"] * g["Ks"]) - 1.0 / (4 * g["alpha2"] * g["kn1"])
    m1, m2 = mass_bounds(sim)
    km1 = g["k"] * m1          # (15) needs k m1 ≥ 1 + kn1 ρ² > 1
    if gmax <= s_eta:
        holds, det = False, (f"γ < min{{α2, α1Ks, α3Ks}} − 1/(4α2kn1) = {gmax:.4g} ≤ "
                             f"1/(4kn2)+1/(4kn4)+1/(4kn5) = {s_eta:.4g}")
    else:
        holds, det = None, (f"γ would have to lie in ({s_eta:.4g}, {gmax:.4g}); the paper's γ exists only "
                            f"if (15) holds" + (", which it cannot here (next row)" if km1 < 1.0 else ""))
    out.append(Condition("η terms (γ)", "γ > 1/(4kn2) + 1/(4kn4) + 1/(4kn5)", holds, det))
    if km1 < 1.0:
        out.append(Condition("(15)/(55): k", "k ≥ (1 + kn1 ρ²(x̄))/m1", False,
                             f"k·m1 = {g['k']:.4g}·{m1:.4g} = {km1:.3g} < 1: (15) cannot hold for any kn1 "
                             f"(m1 = {m1:.4g}, m2 = {m2:.4g} kg m²); monotone V is then only empirical"))
    else:
        out.append(Condition("(15)/(55): k", "k ≥ (1 + kn1 ρ²(x̄))/m1", None,
                             f"k·m1 = {km1:.3g} ≥ 1, but ρ(·) of (9) is not known in closed form: "
                             f"cannot be certified"))
    out.append(Condition("(54) as printed", "min{γ, 1, kf, kL} > Σ 1/(4kn_i)",
                         None if min(1.0, g["kf"], g["kL"]) > s_all else False,
                         f"min{{1, kf, kL}} = {min(1.0, g['kf'], g['kL']):.4g} vs Σ = {s_all:.4g}"
                         + ("; γ cannot be certified" if min(1.0, g["kf"], g["kL"]) > s_all else "")))
    snap_row = sim._split_row(sim._last_row)
    out.append(dt_check(sim, float(snap_row["K_f"]), float(snap_row["K_L"]), current_fp(sim)))
    return out


def current_fp(sim) -> np.ndarray:
    """f_t'(l) of each tendon at the current state (the controller's smooth law)."""
    from ..model.elastic import tendon_law_scalar
    L = sim.layout
    x = sim.x
    l = sim.J_j @ L.q(x) + sim.R_a * L.theta(x)
    return np.array([tendon_law_scalar(li, sim.law, sim.k1, sim.k3, False)[1] for li in l])
