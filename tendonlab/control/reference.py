"""Plain-numpy reference ("oracle") of the adaptive partial-state-feedback controller.

This module is the independent check of the fast numba kernel (``tendonlab.control.kernel``).
It is written from the paper (Okur, Zergeroglu, Tatlicioglu, Aksoy) and from
``tendonlab/control/derivation.md``, for readability and not for speed. Equation numbers
like "(41)" are the paper's; "[D7.1]" are sections of the shared worked derivation, and
"§7" are sections of ``derivation.md`` next to this file.

What is here
------------
* :class:`RefParams`, :class:`RefTime` -- the controller's constants and the time-only signals.
* :func:`tendon_law`, :func:`pretension_map` -- f_t(l), F', F'' and f_d = Φ(g), D = ∂Φ/∂g.
* :func:`step2` -- everything of backstepping steps 1 and 2: e, e_f, g, f_d (13), η_f (11),
  W1 (37), Ω1 (38), K_f (43, corrected), Λ (42) and u_L (41).
* :func:`directional` -- directional derivative of any of these functions by complex step
  (or by central finite differences, for checking the complex step).
* :func:`udot_L_parts` -- Ω2, Ω3, Ω4, W2, Θ of (47) by complex step of :func:`step2` along
  the directions of [D7.1], and the actuator torque τ_a (48) with K_L (49).
* :func:`closed_forms_base` -- the closed forms of [D7.3] (linear tendons, no pretension),
  coded independently of the complex-step path.
* :func:`filters_rhs`, :func:`w_dot`, :func:`phi_r_hat_21` -- the velocity-free filters
  (20), (27) and the implementable adaptive law (21, corrected).
* :func:`chi_compact`, :func:`chi_paper`, :func:`chi_from_dynamics` -- the auxiliary signal χ
  of (7)/(8) with Pinocchio, to check erratum 2.

Complex step
------------
Every operation on a state-dependent quantity is complex-analytic: no ``abs``, no
``np.linalg.norm`` (squared Frobenius norms are written as ``sum(A * A)``), no ``max`` of a
state-dependent value except the log-sum-exp shift, which uses the real part only (shifting by
any real constant leaves the function unchanged, so the complex step stays exact). With
h = 1e-30 the complex-step derivative is exact to round-off: there is no subtraction.

Units: q, θ [rad], l [m], f [N], τ_a [N m], time [s]; R_a [m], J [kg m^2], B [N m s].
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields, replace

import numpy as np

LAW_LINEAR = 0          # f = k1 l
LAW_STIFFENING = 1      # f = k1 l + k3 l^3
PRETENSION_MODES = ("none", "constant", "smooth")


# --------------------------------------------------------------------------------------------
# parameters and time-only signals
# --------------------------------------------------------------------------------------------
@dataclass
class RefParams:
    """Constants of the controller (all known to it; nothing here is a plant parameter).

    Shapes: m tendons, n links, p = len(φ_r).
    J_j (m, n) constant routing matrix [m]; P = J_j (J_jᵀJ_j)⁻¹ (m, n) [1/m];
    N (m,) positive null vector of J_jᵀ (or None); R_a (m,) pulley radii [m];
    law_code 0 linear (f = k1 l) / 1 stiffening (f = k1 l + k3 l³), k1 [N/m], k3 [N/m³];
    pretension "none" (Φ = P g) | "constant" (Φ = P g + λ0 N) | "smooth" (log-sum-exp),
    lambda0 [N], beta [1/N];
    gains alpha1, alpha2, alpha3, k, Ks, kf, kn2, kn3, kn4 (all > 0), Jbar ≥ max J [kg m²];
    Gamma (p,) diagonal of Γ (14); Gamma1 (2m,) diagonal of Γ1 (44).
    Step-3 constants (defaults are the derivation's §9 gains): kf1, kf2 filter gains of A0 (27),
    kL, kn5, kn6 of K_L (49), Gamma2 (2m,) diagonal of Γ2 (50) (None: ones).
    """

    J_j: np.ndarray
    P: np.ndarray
    N: np.ndarray | None
    R_a: np.ndarray
    law_code: int
    k1: float
    k3: float
    pretension: str
    lambda0: float
    beta: float
    alpha1: float
    alpha2: float
    alpha3: float
    k: float
    Ks: float
    kf: float
    kn2: float
    kn3: float
    kn4: float
    Jbar: float
    Gamma: np.ndarray
    Gamma1: np.ndarray
    kf1: float = 1000.0
    kf2: float = 2.5e5
    kL: float = 1.0
    kn5: float = 2.0
    kn6: float = 2.0
    Gamma2: np.ndarray | None = None

    def __post_init__(self):
        if self.pretension not in PRETENSION_MODES:
            raise ValueError(f"pretension must be one of {PRETENSION_MODES}, got {self.pretension!r}")
        if self.pretension != "none" and self.N is None:
            raise ValueError(f"pretension {self.pretension!r} needs a null vector N of J_j^T")
        if self.law_code not in (LAW_LINEAR, LAW_STIFFENING):
            raise ValueError(f"law_code must be 0 (linear) or 1 (stiffening), got {self.law_code!r}")
        if self.Gamma2 is None:
            self.Gamma2 = np.ones(2 * self.m)

    @property
    def m(self) -> int:
        return self.J_j.shape[0]

    @property
    def n(self) -> int:
        return self.J_j.shape[1]

    @classmethod
    def make(cls, J_j, R_a, N=None, **kw) -> "RefParams":
        """Build with P = J_j (J_jᵀ J_j)⁻¹ computed here; R_a may be a scalar (broadcast to m)."""
        J_j = np.asarray(J_j, dtype=float)
        m = J_j.shape[0]
        P = J_j @ np.linalg.inv(J_j.T @ J_j)
        R_a = np.broadcast_to(np.asarray(R_a, dtype=float), (m,)).copy()
        N = None if N is None else np.asarray(N, dtype=float)
        for key in ("Gamma", "Gamma1", "Gamma2"):
            if key in kw and kw[key] is not None:
                kw[key] = np.asarray(kw[key], dtype=float)
        return cls(J_j=J_j, P=P, N=N, R_a=R_a, **kw)


@dataclass
class RefTime:
    """Time-only signals at one instant t.

    q_d, qd_d (= q̇_d), qdd_d (= q̈_d): (n,); Y_d = Y(q_d, q̇_d, q̈_d), Yd_dot, Yd_ddot: (n, p).
    Their time derivatives are (qd_d, qdd_d, ·) and (Yd_dot, Yd_ddot, ·).
    """

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    Y_d: np.ndarray
    Yd_dot: np.ndarray
    Yd_ddot: np.ndarray

    def time_tangent(self) -> dict:
        """Tangent of the signals that :func:`step2` reads, for the direction ∂/∂t."""
        return {"q_d": self.qd_d, "qd_d": self.qdd_d, "Y_d": self.Yd_dot, "Yd_dot": self.Yd_ddot}


# --------------------------------------------------------------------------------------------
# small analytic helpers
# --------------------------------------------------------------------------------------------
def fro2(A) -> complex | float:
    """Squared Frobenius norm ‖A‖_F² written as a sum of squares (complex-analytic, no abs)."""
    A = np.asarray(A)
    return np.sum(A * A)


def tendon_law(l, prm: RefParams):
    """(f_t, F', F'') elementwise at elongation l (m,) [m] -> [N], [N/m], [N/m²]."""
    if prm.law_code == LAW_LINEAR:
        f = prm.k1 * l
        fp = prm.k1 * np.ones_like(l)
        fpp = np.zeros_like(l)
    else:
        f = prm.k1 * l + prm.k3 * l ** 3
        fp = prm.k1 + 3.0 * prm.k3 * l ** 2
        fpp = 6.0 * prm.k3 * l
    return f, fp, fpp


def pretension_map(g, prm: RefParams):
    """f_d = Φ(g) (13) and D = ∂Φ/∂g (m, n); returns (f_d, D, λ).

    "none":     Φ = P g,            D = P, λ = 0 (the paper's (13));
    "constant": Φ = P g + λ0 N,     D = P, λ = λ0;
    "smooth":   Φ = P g + N λ(g),   λ = λ0 + β⁻¹ ln Σ exp(β s_i), s = −(P g) ⊘ N,
                D = P − N (π ⊘ N)ᵀ P with π = softmax(β s).
    In every mode J_jᵀ Φ(g) = g and J_jᵀ D = I_n, because J_jᵀ N = 0.
    """
    Pg = prm.P @ g
    if prm.pretension == "none":
        return Pg, prm.P.astype(Pg.dtype), 0.0 * Pg[0]
    if prm.pretension == "constant":
        return Pg + prm.lambda0 * prm.N, prm.P.astype(Pg.dtype), prm.lambda0 + 0.0 * Pg[0]
    s = -Pg / prm.N
    c = np.max(np.real(s))                 # real shift: exact for complex step
    z = np.exp(prm.beta * (s - c))
    S = np.sum(z)
    lam = prm.lambda0 + c + np.log(S) / prm.beta
    pi = z / S
    D = prm.P - np.outer(prm.N, pi / prm.N) @ prm.P
    return Pg + prm.N * lam, D, lam


def A0_matrix(m: int, kf1: float, kf2: float) -> np.ndarray:
    """A0 = [[−kf1 I, I], [−kf2 I, 0]] (2m × 2m) of (26); Hurwitz iff kf1, kf2 > 0."""
    I = np.eye(m)
    return np.block([[-kf1 * I, I], [-kf2 * I, np.zeros((m, m))]])


def filters_rhs(theta, f_t, tau_a, eps0, eps1, eps2, v0, kf1: float, kf2: float) -> dict:
    """Right-hand sides of the parameter-free filters (27); all states are (2m,).

    ε̇0 = A0 ε0 + [kf1 θ; kf2 θ],  ε̇1 = A0 ε1 + [θ; 0],  ε̇2 = A0 ε2 + [0; f_t],  v̇0 = A0 v0 + [0; τ_a].
    Written blockwise: for x = [x1; x2], A0 x = [−kf1 x1 + x2; −kf2 x1].
    """
    theta = np.asarray(theta)
    m = theta.shape[0]
    zero = np.zeros(m, dtype=np.result_type(theta, f_t, tau_a, eps0, eps1, eps2, v0))

    def A0x(x):
        return np.concatenate([-kf1 * x[:m] + x[m:], -kf2 * x[:m]])

    return {
        "eps0": A0x(eps0) + np.concatenate([kf1 * theta, kf2 * theta]),
        "eps1": A0x(eps1) + np.concatenate([theta, zero]),
        "eps2": A0x(eps2) + np.concatenate([zero, f_t]),
        "v0": A0x(v0) + np.concatenate([zero, tau_a]),
    }


def w_dot(e, w, prm: RefParams):
    """ẇ of (20): (α2 − kα1) e − (α3 + kα2)(w − k e); w = e_f + k e (19)."""
    return (prm.alpha2 - prm.k * prm.alpha1) * e - (prm.alpha3 + prm.k * prm.alpha2) * (w - prm.k * e)


def phi_r_hat_21(phi_r_hat0, Gamma, I_a, I_b, Y_d, e, Y_d0, e0):
    """Implementable φ̂_r of (21, corrected): φ̂_r(0) + Γ[I_a + Y_dᵀe − Y_d(0)ᵀe(0) − I_b].

    I_a = ∫ Y_dᵀ(α1 e + α2 e_f) dσ and I_b = ∫ Ẏ_dᵀ e dσ are two integrator states
    (see :func:`phi_r_integrals_rhs`). The paper prints "+ Γ∫Ẏ_dᵀe" and omits φ̂_r(0).
    """
    return phi_r_hat0 + Gamma * (I_a + Y_d.T @ e - Y_d0.T @ e0 - I_b)


def phi_r_integrals_rhs(tsig: RefTime, e, e_f, prm: RefParams):
    """(İ_a, İ_b) = (Y_dᵀ(α1 e + α2 e_f), Ẏ_dᵀ e) for :func:`phi_r_hat_21`."""
    return tsig.Y_d.T @ (prm.alpha1 * e + prm.alpha2 * e_f), tsig.Yd_dot.T @ e


# --------------------------------------------------------------------------------------------
# steps 1 and 2: f_d (13), η_f (11), W1 (37), Ω1 (38), K_f (43), u_L (41)
# --------------------------------------------------------------------------------------------
def step2(tsig: RefTime, q, theta, l, w, phi_r_hat, phi_1_hat, eps02, eps12, eps22,
          prm: RefParams) -> dict:
    """u_L (41) and its ingredients, from measured signals and controller states only.

    Inputs: q (n,), θ (m,), l (m,) [m] (the measured tension is f_t(l)), w (n,) of (19),
    φ̂_r (p,), φ̂1 = [Ĵ; B̂] (2m,), ε02, ε12, ε22 (m,) (second halves of ε0, ε1, ε2 of (27)).

    Returns a dict with keys
      e, e_f, s (= α1 e + α2 e_f), qdot_k (= q̇_d + s, [D2.1]), g (braces of (13)),
      f_d (13), D (= ∂Φ/∂g), lam (pretension λ), g_k, H ([D6.1]: ġ = g_k − Hη),
      f_t, Fp (F'), Fpp (F''), eta_f (11), a, b, W1 (37), Omega1 (38, m×n), FR (= F'R_a),
      K_f (43, corrected), Lambda (42, m×m), u_L (41), phi_1_hat_dot (44).
    """
    k, Ks, a1, a2, a3 = prm.k, prm.Ks, prm.alpha1, prm.alpha2, prm.alpha3
    J_j, R_a = prm.J_j, prm.R_a
    m, n = J_j.shape

    e = tsig.q_d - q                                   # (4)
    e_f = w - k * e                                    # (19)
    s = a1 * e + a2 * e_f
    qdot_k = tsig.qd_d + s                             # q̇ = q̇_k − η  [D2.1]

    g = -tsig.Y_d @ phi_r_hat + k * Ks * e_f - Ks * e  # braces of (13)
    f_d, D, lam = pretension_map(g, prm)               # (13)
    g_k = -tsig.Yd_dot @ phi_r_hat + k * Ks * (a2 * e - a3 * e_f) + Ks * s
    H = (tsig.Y_d * prm.Gamma) @ tsig.Y_d.T + (k * k + 1.0) * Ks * np.eye(n)

    f_t, Fp, Fpp = tendon_law(l, prm)
    eta_f = f_t - f_d                                  # (11)

    a = Fp * (J_j @ qdot_k + R_a * eps02) - D @ g_k    # J-part of (37)
    b = -Fp * R_a * (eps12 + theta)                    # B-part of (37)
    W1 = np.hstack([np.diag(a), np.diag(b)])           # (37): W1 φ1 = J a + B b
    Omega1 = Fp[:, None] * J_j - D @ H                 # (38), m × n

    FR = Fp * R_a                                      # diagonal of F'R_a
    K_f = (prm.kf + prm.kn2 * prm.Jbar ** 2 * fro2(Omega1)
           + prm.kn3 * prm.Jbar ** 2 * fro2(FR)        # (43) corrected: ‖F'R_a‖_F², not ‖Λ‖²
           + prm.kn4 * fro2(J_j))
    Lam = 1.0 / FR                                     # (42), diagonal
    u_L = -Lam * (K_f * eta_f + W1 @ phi_1_hat) + R_a * eps22   # (41)
    phi_1_hat_dot = prm.Gamma1 * (W1.T @ eta_f)       # (44)

    return {
        "e": e, "e_f": e_f, "s": s, "qdot_k": qdot_k, "g": g, "f_d": f_d, "D": D, "lam": lam,
        "g_k": g_k, "H": H, "f_t": f_t, "Fp": Fp, "Fpp": Fpp, "eta_f": eta_f, "a": a, "b": b,
        "W1": W1, "Omega1": Omega1, "FR": FR, "K_f": K_f, "Lambda": np.diag(Lam), "u_L": u_L,
        "phi_1_hat_dot": phi_1_hat_dot,
    }


# --------------------------------------------------------------------------------------------
# directional derivatives
# --------------------------------------------------------------------------------------------
def _shift(x, t, h):
    """x + h t, fieldwise for dataclasses (t a dict or a dataclass of the same type)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        tv = t if isinstance(t, dict) else {f.name: getattr(t, f.name) for f in fields(t)}
        return replace(x, **{name: _shift(getattr(x, name), tan, h)
                             for name, tan in tv.items() if tan is not None})
    return np.asarray(x) + h * np.asarray(t)


def _map_out(fn, out):
    if isinstance(out, dict):
        return {key: fn(val) for key, val in out.items()
                if val is not None and np.issubdtype(np.asarray(val).dtype, np.number)}
    return fn(out)


def directional(fn, args: dict, tangents: dict, h: float = 1e-30, method: str = "complex"):
    """Derivative of fn(**args) along the tangents (a dict keyed like args; missing = 0).

    A dataclass argument (e.g. a :class:`RefTime`) takes a dict (or a dataclass) of
    per-field tangents. The outputs may be an array or a dict of arrays; the result has the
    same structure.
      method="complex": Im f(x + i h t) / h            (exact to round-off; h = 1e-30)
      method="central": (f(x + h t) − f(x − h t)) / 2h  (error O(h²) + O(ε_mach/h))
      method="central4": 4th-order 5-point stencil   (error O(h⁴) + O(ε_mach/h))
    For the finite-difference methods h is the step along the tangent as given; scale it to the
    tangent's size (the complex step needs no such care).
    """
    if method == "complex":
        xa = dict(args)
        for key, tan in tangents.items():
            xa[key] = _shift(args[key], tan, 1j * h)
        return _map_out(lambda v: np.imag(v) / h, fn(**xa))
    stencils = {"central": ((1, 0.5),), "central4": ((1, 2.0 / 3.0), (2, -1.0 / 12.0))}
    if method in stencils:
        terms = []                                      # (weight, f(x + j h t)), (weight, f(x − j h t))
        for j, c in stencils[method]:
            for sign in (1, -1):
                xa = dict(args)
                for key, tan in tangents.items():
                    xa[key] = _shift(args[key], tan, sign * j * h)
                terms.append((sign * c / h, fn(**xa)))
        first = terms[0][1]
        if isinstance(first, dict):
            return {key: sum(c * np.asarray(out[key]) for c, out in terms)
                    for key in _map_out(lambda v: v, first)}
        return sum(c * np.asarray(out) for c, out in terms)
    raise ValueError(f"method must be 'complex', 'central' or 'central4', got {method!r}")


# --------------------------------------------------------------------------------------------
# step 3: Ω2, Ω3, Ω4, W2 (47), τ_a (48), K_L (49)
# --------------------------------------------------------------------------------------------
def step2_args(tsig, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, prm) -> dict:
    """The keyword arguments of :func:`step2` from full filter states ε0, ε1, ε2 (2m,)."""
    m = prm.m
    return dict(tsig=tsig, q=q, theta=theta, l=l, w=w, phi_r_hat=phi_r_hat, phi_1_hat=phi_1_hat,
                eps02=eps0[m:], eps12=eps1[m:], eps22=eps2[m:], prm=prm)


def known_tangent(tsig, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, prm,
                  base: dict | None = None) -> dict:
    """Tangent of the measurable part of ξ̇ ([D7.1] braces) as a dict for :func:`step2`.

    t advances (q_d += q̇_d, q̇_d += q̈_d, Y_d += Ẏ_d, Ẏ_d += Ÿ_d); q += q̇_k; θ += ε02;
    l += J_j q̇_k + R_a ε02; w += ẇ (20); φ̂1 += Γ1 W1ᵀ η_f (44); φ̂_r += 0 (all of (14) is in
    the η-directions); ε02, ε12, ε22 += their (27) derivatives (ε̇02 = kf2(θ − ε01),
    ε̇12 = −kf2 ε11, ε̇22 = f_t − kf2 ε21).
    """
    m = prm.m
    if base is None:
        base = step2(**step2_args(tsig, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, prm))
    eps02 = eps0[m:]
    return {
        "tsig": tsig.time_tangent(),
        "q": base["qdot_k"],
        "theta": eps02,
        "l": prm.J_j @ base["qdot_k"] + prm.R_a * eps02,
        "w": w_dot(base["e"], w, prm),
        "phi_1_hat": base["phi_1_hat_dot"],
        "eps02": prm.kf2 * (theta - eps0[:m]),
        "eps12": -prm.kf2 * eps1[:m],
        "eps22": base["f_t"] - prm.kf2 * eps2[:m],
    }


def eta_tangent(i: int, tsig: RefTime, prm: RefParams) -> dict:
    """Tangent of ξ per unit η_i: q̇ ∋ −e_i, l̇ ∋ −J_j e_i, φ̂̇_r ∋ Γ Y_dᵀ e_i ([D7.1], (14))."""
    ei = np.zeros(prm.n)
    ei[i] = 1.0
    return {"q": -ei, "l": -prm.J_j @ ei, "phi_r_hat": prm.Gamma * (tsig.Y_d.T @ ei)}


def theta_tangent(j: int, prm: RefParams) -> dict:
    """Tangent of ξ per unit θ̇_j (carries r̃2 and Θφ2): θ += e_j, l += R_a e_j."""
    ej = np.zeros(prm.m)
    ej[j] = 1.0
    return {"theta": ej, "l": prm.R_a * ej}


def udot_L_parts(tsig: RefTime, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, v0,
                 prm: RefParams, phi_2_hat=None, h: float = 1e-30) -> dict:
    """The open loop (47) η̇_L = Ω2 + W2 φ2 + Ω3 η + Ω4 r̃2 + τ_a and the control law (48)-(50).

    Filter states ε0, ε1, ε2, v0 are full (2m,) vectors [x1; x2]. u̇_L is decomposed as
    [D7.1]:  u̇_L = U_known − Ω3 η − Ω4 r̃2 − W2 φ2, with
      U_known = ∂u_L along :func:`known_tangent`         (the braces of [D7.1]),
      Ω3[:, i] = −∂u_L along :func:`eta_tangent` (i)      (m × n),
      U_θ*[:, j] = ∂u_L along :func:`theta_tangent` (j),   Ω4 = −U_θ*  (m × m),
      Θ = [diag(v02 − R_a ε22), −diag(ε12 + θ)] (m × 2m),  W2 = Ω4 Θ   (θ̇ = ε02 + r̃2 + Θ φ2, (31)),
      Ω2 = −kf2 v01 − U_known                               (v̇02 = −kf2 v01 + τ_a, (27)).
    Then η_L = v02 − u_L (39), K_L = kL + kn5‖Ω3‖_F² + kn6‖Ω4‖_F² (49, Frobenius) and, if φ̂2
    is given, τ_a = −K_L η_L − Ω2 − W2 φ̂2 − (F'R_a)ᵀ η_f (48) and φ̂̇2 = Γ2 W2ᵀ η_L (50).

    Returns the dict of :func:`step2` plus keys
      U_known, Omega2 (m,), Omega3 (m, n), Omega4 (m, m), U_theta_star (m, m), Theta (m, 2m),
      W2 (m, 2m), eta_L (m,), K_L, and (with φ̂2) tau_a (m,), phi_2_hat_dot (2m,).
    """
    m, n = prm.m, prm.n
    args = step2_args(tsig, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, prm)
    out = step2(**args)
    U_known = directional(step2, args, known_tangent(tsig, q, theta, l, w, phi_r_hat, phi_1_hat,
                                                     eps0, eps1, eps2, prm, base=out), h)["u_L"]
    Omega3 = np.empty((m, n))
    for i in range(n):
        Omega3[:, i] = -directional(step2, args, eta_tangent(i, tsig, prm), h)["u_L"]
    U_theta_star = np.empty((m, m))
    for j in range(m):
        U_theta_star[:, j] = directional(step2, args, theta_tangent(j, prm), h)["u_L"]
    Omega4 = -U_theta_star
    v01, v02 = v0[:m], v0[m:]
    Theta = np.hstack([np.diag(v02 - prm.R_a * eps2[m:]), -np.diag(eps1[m:] + theta)])
    W2 = Omega4 @ Theta
    Omega2 = -prm.kf2 * v01 - U_known
    eta_L = v02 - out["u_L"]                           # (39)
    K_L = prm.kL + prm.kn5 * fro2(Omega3) + prm.kn6 * fro2(Omega4)   # (49), Frobenius
    out.update(U_known=U_known, Omega2=Omega2, Omega3=Omega3, Omega4=Omega4,
               U_theta_star=U_theta_star, Theta=Theta, W2=W2, eta_L=eta_L, K_L=K_L)
    if phi_2_hat is not None:
        out["tau_a"] = -K_L * eta_L - Omega2 - W2 @ phi_2_hat - out["FR"] * out["eta_f"]   # (48)
        out["phi_2_hat_dot"] = prm.Gamma2 * (W2.T @ eta_L)                                  # (50)
    return out


def theta_dot_31(eps0, eps1, eps2, v0, theta, r2_tilde, J, B, R_a):
    """θ̇ of (31) = ε02 + r̃2 + Θ φ2 with φ2 = [1/J; B/J]  (truth only: needs J, B, r̃2)."""
    m = theta.shape[0]
    return (eps0[m:] + r2_tilde + (v0[m:] - R_a * eps2[m:]) / J - B / J * (eps1[m:] + theta))


# --------------------------------------------------------------------------------------------
# closed forms of [D7.3] (linear tendons, pretension "none": D = P) -- independent code path
# --------------------------------------------------------------------------------------------
def closed_forms_base(tsig: RefTime, q, theta, l, w, phi_r_hat, phi_1_hat, eps0, eps1, eps2, v0,
                      prm: RefParams) -> dict:
    """Hand-derived u_L and its partial derivatives in the base case (§7.3 of derivation.md).

    Requires prm.law_code == 0 (f_t = K l, K = k1) and prm.pretension == "none" (D = P).
    Then Ω1, K_f and Λ depend on t only. Returns a dict with keys
      eta_f, a, b, Omega1, K_f, Kf_dot, u_L, U_q_star, U_theta_star, U_phi_r, U_w, U_t,
      Omega2, Omega3, Omega4, W2.
    """
    if prm.law_code != LAW_LINEAR or prm.pretension != "none":
        raise ValueError("closed_forms_base needs linear tendons and pretension 'none'")
    K, k, Ks, a1, a2, a3 = prm.k1, prm.k, prm.Ks, prm.alpha1, prm.alpha2, prm.alpha3
    J_j, P, R_a, Gam = prm.J_j, prm.P, prm.R_a, prm.Gamma
    m, n = J_j.shape
    Yd, Ydd, Yddd = tsig.Y_d, tsig.Yd_dot, tsig.Yd_ddot
    qd_d, qdd_d = tsig.qd_d, tsig.qdd_d
    eps01, eps02 = eps0[:m], eps0[m:]
    eps11, eps12 = eps1[:m], eps1[m:]
    eps21, eps22 = eps2[:m], eps2[m:]
    v01, v02 = v0[:m], v0[m:]
    Jh, Bh = phi_1_hat[:m], phi_1_hat[m:]              # Ĵ, B̂ (diagonals)
    Lam = 1.0 / (K * R_a)                              # Λ = (K R_a)⁻¹ (diagonal)
    I_n = np.eye(n)

    # states and step-2 quantities, written out again
    e = tsig.q_d - q
    e_f = w - k * e
    qdot_k = qd_d + a1 * e + a2 * e_f
    g = -Yd @ phi_r_hat + k * Ks * e_f - Ks * e
    g_k = -Ydd @ phi_r_hat + k * Ks * (a2 * e - a3 * e_f) + Ks * (a1 * e + a2 * e_f)
    f_t = K * l
    eta_f = f_t - P @ g
    a = K * (J_j @ qdot_k + R_a * eps02) - P @ g_k
    b = -K * R_a * (eps12 + theta)
    GYt = Gam[:, None] * Yd.T                          # Γ Y_dᵀ (p × n)
    H = Yd @ GYt + (k * k + 1) * Ks * I_n
    Omega1 = K * J_j - P @ H
    K_f = (prm.kf + prm.kn2 * prm.Jbar ** 2 * np.sum(Omega1 ** 2)
           + prm.kn3 * prm.Jbar ** 2 * np.sum((K * R_a) ** 2) + prm.kn4 * np.sum(J_j ** 2))
    u_L = -Lam * (K_f * eta_f + Jh * a + Bh * b) + R_a * eps22

    # partial derivatives
    Om1_dot = -P @ (Ydd @ GYt + Yd @ (Gam[:, None] * Ydd.T))
    Kf_dot = 2 * prm.kn2 * prm.Jbar ** 2 * np.sum(Omega1 * Om1_dot)
    c_q = (k * a2 - a1) * K * J_j + Ks * (a1 + k * k * a3) * P       # ∂a/∂q
    U_q_star = -Lam[:, None] * (K_f * (K * J_j - (k * k + 1) * Ks * P) + Jh[:, None] * c_q)
    U_theta_star = np.diag(Bh) - K_f * np.eye(m)
    U_phi_r = -Lam[:, None] * (K_f * P @ Yd + Jh[:, None] * (P @ Ydd))
    Omega3 = -Lam[:, None] * (K_f * Omega1 + Jh[:, None] * (c_q - P @ Ydd @ GYt))
    U_w = -Lam[:, None] * (-k * Ks * K_f * P
                           + Jh[:, None] * (a2 * K * J_j - Ks * (a2 - k * a3) * P))
    da_dt = (K * J_j @ (qdd_d + (a1 - k * a2) * qd_d)
             - P @ (-Yddd @ phi_r_hat + Ks * (a1 + k * k * a3) * qd_d))
    U_t = -Lam * (Kf_dot * eta_f + K_f * (P @ (Ydd @ phi_r_hat + (k * k + 1) * Ks * qd_d))
                  + Jh * da_dt)
    wd = (a2 - k * a1) * e - (a3 + k * a2) * (w - k * e)
    W1 = np.hstack([np.diag(a), np.diag(b)])
    phi1_dot = prm.Gamma1 * (W1.T @ eta_f)
    braces = (U_t + U_q_star @ qdot_k + U_theta_star @ eps02 + U_w @ wd
              - Jh * (prm.kf2 * (theta - eps01)) + Bh * (-prm.kf2 * eps11)
              + R_a * (f_t - prm.kf2 * eps21) - Lam * (W1 @ phi1_dot))
    Omega2 = -prm.kf2 * v01 - braces
    Omega4 = K_f * np.eye(m) - np.diag(Bh)
    Theta = np.hstack([np.diag(v02 - R_a * eps22), -np.diag(eps12 + theta)])
    W2 = Omega4 @ Theta
    return {"eta_f": eta_f, "a": a, "b": b, "Omega1": Omega1, "K_f": K_f, "Kf_dot": Kf_dot,
            "u_L": u_L, "U_q_star": U_q_star, "U_theta_star": U_theta_star, "U_phi_r": U_phi_r,
            "U_w": U_w, "U_t": U_t, "Omega2": Omega2, "Omega3": Omega3, "Omega4": Omega4,
            "W2": W2}


# --------------------------------------------------------------------------------------------
# χ of (7)/(8) with Pinocchio (erratum 2)
# --------------------------------------------------------------------------------------------
def mass_matrix(model, data, q):
    """M(q) from CRBA (Pinocchio fills the upper triangle only)."""
    import pinocchio as pin
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def mass_matrix_derivative(model, data, q):
    """dM[j] = ∂M/∂q_j (n, n, n), exact, from Pinocchio's RNEA derivatives.

    ∂τ/∂q at (q, v = 0, a) equals ∂(M(q) a + G(q))/∂q; with a = e_k, minus the a = 0 value,
    its column j is (∂M/∂q_j) e_k.
    """
    import pinocchio as pin
    nv = model.nv
    z = np.zeros(nv)
    dG = np.array(pin.computeRNEADerivatives(model, data, q, z, z)[0])
    dM = np.empty((nv, nv, nv))
    for kk in range(nv):
        ek = np.zeros(nv)
        ek[kk] = 1.0
        dtau_dq = np.array(pin.computeRNEADerivatives(model, data, q, z, ek)[0])
        dM[:, :, kk] = (dtau_dq - dG).T                # dM[j, :, k] = (∂M/∂q_j)[:, k]
    return dM


def christoffel_matrix(model, data, q, x, dM=None):
    """Christoffel V_m(q, x)_ij = Σ_k c_ijk x_k, c_ijk = ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk).

    It is the one factorisation with V_m(q, x) y = V_m(q, y) x (c_ijk symmetric in j, k).
    """
    if dM is None:
        dM = mass_matrix_derivative(model, data, q)
    # dM[a, i, j] = ∂M_ij/∂q_a; the three terms as arrays indexed (i, j, k)
    c = 0.5 * (np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - dM)
    return np.einsum("ijk,k->ij", c, x)


def coriolis_matrix(model, data, q, x, kind="christoffel", dM=None):
    """V_m(q, x): kind "christoffel", "pinocchio" (pin.computeCoriolisMatrix) or a callable
    kind(q, x) -> (n, n) (any other factorisation, e.g. Christoffel + a skew S(x) with S(x) x = 0).

    Measured (tests/test_reference.py): Pinocchio's matrix equals the Christoffel one to
    round-off on fixed-base revolute chains, so it too satisfies V_m(q, x) y = V_m(q, y) x.
    """
    if callable(kind):
        return np.asarray(kind(q, x))
    if kind == "christoffel":
        return christoffel_matrix(model, data, q, x, dM)
    if kind == "pinocchio":
        import pinocchio as pin
        return np.array(pin.computeCoriolisMatrix(model, data, q, x))
    raise ValueError(f"kind must be 'christoffel' or 'pinocchio', got {kind!r}")


def desired_torque(model, data, q_d, qd_d, qdd_d, F_d):
    """τ_d = Y_d φ_r = M(q_d) q̈_d + C(q_d, q̇_d) q̇_d + G(q_d) + F_d q̇_d."""
    import pinocchio as pin
    return np.array(pin.rnea(model, data, q_d, qd_d, qdd_d)) + F_d * qd_d


def _chi_common(model, data, q, qdot, q_d, qd_d, e_f, alpha1, alpha2):
    import pinocchio as pin
    e = q_d - q
    s = alpha1 * e + alpha2 * e_f
    eta = (qd_d - qdot) + s                            # (5)
    M = mass_matrix(model, data, q)
    G = np.array(pin.computeGeneralizedGravity(model, data, q))
    return e, s, eta, M, G


def chi_compact(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, alpha1, alpha2, alpha3,
                tau_d=None, V_m="christoffel"):
    """Corrected χ of (8) (derivation [D3]); valid for ANY factorisation V_m:

    χ = M q̈_d + V_m(q, q̇)(q̇_d + s) + F_d q̇ + G − Y_d φ_r + α1 M(η − s) + α2 M(α2 e − α3 e_f),
    s = α1 e + α2 e_f, η from (5). F_d (n,) diagonal; tau_d = Y_d φ_r (default: the model's).
    """
    e, s, eta, M, G = _chi_common(model, data, q, qdot, q_d, qd_d, e_f, alpha1, alpha2)
    if tau_d is None:
        tau_d = desired_torque(model, data, q_d, qd_d, qdd_d, F_d)
    V = coriolis_matrix(model, data, q, qdot, V_m)
    return (M @ qdd_d + V @ (qd_d + s) + F_d * qdot + G - tau_d
            + alpha1 * M @ (eta - s) + alpha2 * M @ (alpha2 * e - alpha3 * e_f))


def chi_paper(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, alpha1, alpha2, alpha3,
              tau_d=None, V_m="christoffel", fd_fix: bool = False):
    """χ as printed in (8); with fd_fix=True its F_d q̇_d is replaced by F_d q̇ (erratum 2)."""
    e, s, eta, M, G = _chi_common(model, data, q, qdot, q_d, qd_d, e_f, alpha1, alpha2)
    if tau_d is None:
        tau_d = desired_torque(model, data, q_d, qd_d, qdd_d, F_d)
    dM = mass_matrix_derivative(model, data, q) if (isinstance(V_m, str) and V_m == "christoffel") else None

    def V(x):
        return coriolis_matrix(model, data, q, x, V_m, dM)

    return (M @ qdd_d + V(qd_d) @ qd_d + F_d * (qdot if fd_fix else qd_d) + G - tau_d
            + alpha1 * M @ (eta - alpha1 * e - alpha2 * e_f)
            + alpha2 * M @ (-alpha3 * e_f + alpha2 * e)
            - V(eta) @ (qd_d + s) + V(qd_d) @ s + V(qd_d + s) @ s)


def chi_from_dynamics(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, f_t, J_j, F_d,
                      alpha1, alpha2, alpha3, k, tau_d=None, V_m="christoffel"):
    """χ from its definition (7): χ := M η̇ + V_m(q, q̇) η − Y_d φ_r + α2 k M η − J_jᵀ f_t.

    q̈ is the true acceleration of (1): M q̈ = −J_jᵀ f_t − (C q̇ + G) − F_d q̇ (Pinocchio's
    nonLinearEffects, independent of the factorisation); ė_f from (6).
    """
    import pinocchio as pin
    e, s, eta, M, G = _chi_common(model, data, q, qdot, q_d, qd_d, e_f, alpha1, alpha2)
    if tau_d is None:
        tau_d = desired_torque(model, data, q_d, qd_d, qdd_d, F_d)
    nle = np.array(pin.nonLinearEffects(model, data, q, qdot))
    qdd = np.linalg.solve(M, -J_j.T @ f_t - nle - F_d * qdot)           # (1)
    e_dot = qd_d - qdot
    ef_dot = -alpha3 * e_f + alpha2 * e - k * eta                         # (6)
    eta_dot = qdd_d - qdd + alpha1 * e_dot + alpha2 * ef_dot              # d/dt (5)
    V = coriolis_matrix(model, data, q, qdot, V_m)
    return M @ eta_dot + V @ eta - tau_d + alpha2 * k * M @ eta - J_j.T @ f_t
