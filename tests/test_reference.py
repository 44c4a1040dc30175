"""Checks of the numpy reference controller (tendonlab/control/reference.py).

The reference is the oracle the numba kernel is tested against, so it is itself checked here
against things that do not share its code path: central finite differences, the hand-derived
closed forms of derivation.md §7.3, the defining identities (16), (33), (45), (47), (51) at
random states with a known "true" plant, and χ of (7)/(8) with Pinocchio.

Rig (derivation §9): 2 links, 3 tendons, J_j = 0.02 [[1,0],[-1,1],[0,-1]] m, N = (1,1,1),
R_a = 0.01 m, k1 = 2e4 N/m, p = 22. Y_d, Ẏ_d, Ÿ_d are random (n × p) matrices: the controller
treats them as given time signals, so nothing here needs them to come from an arm.
"""
from __future__ import annotations

import numpy as np
import pytest

from tendonlab.control import reference as ref

N_LINK, M_TEND, P_PAR = 2, 3, 22
J_J = 0.02 * np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]])
STEP2_OUTPUTS = ("u_L", "eta_f", "K_f", "W1", "Omega1", "f_d", "D")


def rel(a, b):
    """max |a − b| / max |b| (b the reference; 0/0 = 0)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b))
    diff = np.max(np.abs(a - b))
    return 0.0 if diff == 0 else diff / scale


def make_rig(seed=0, law=0, pretension="smooth"):
    """A random but realistic controller state; returns (args for udot_L_parts, truth dict).

    Filter states sit near their quasi-steady values (ε01 ≈ θ, ε12 ≈ −θ, ε22 ≈ kf1 f_t/kf2,
    v02 ≈ u_L) plus perturbations; tensions are f_d plus a few 1e-2 N. With stiffening tendons
    the pretension is λ0 = 200 N so that f'/k1 ≈ 1.5 (l ≈ 9 mm). The true θ̇ follows (31) from
    a small r̃2 and the true J, B (so v02 is consistent with the actuator velocity).
    """
    rng = np.random.default_rng(seed)
    n, m, p = N_LINK, M_TEND, P_PAR
    prm = ref.RefParams.make(
        J_J, 0.01, N=np.ones(m), law_code=law, k1=2.0e4, k3=5.0e7 if law else 0.0,
        pretension=pretension, lambda0=200.0 if law else 20.0, beta=0.5, alpha1=5.0, alpha2=10.0, alpha3=5.0,
        k=1.5, Ks=10.0, kf=1.0, kn2=2.0, kn3=2.0, kn4=2.0, Jbar=1.2e-4,
        Gamma=0.1 * np.ones(p), Gamma1=1e-7 * np.ones(2 * m), Gamma2=np.ones(2 * m))
    tsig = ref.RefTime(q_d=np.array([-0.8, 0.6]) + 0.3 * rng.normal(size=n),
                       qd_d=0.5 * rng.normal(size=n), qdd_d=0.5 * rng.normal(size=n),
                       Y_d=rng.normal(size=(n, p)), Yd_dot=rng.normal(size=(n, p)),
                       Yd_ddot=rng.normal(size=(n, p)))
    q = tsig.q_d - 0.05 * rng.normal(size=n)
    w = prm.k * (tsig.q_d - q) + 0.02 * rng.normal(size=n)
    theta = 0.3 * rng.normal(size=m)
    phi_r_hat = 0.3 * rng.normal(size=p)
    J_true = 1e-4 * (1 + 0.1 * rng.random(m))
    B_true = 1e-3 * (1 + 0.1 * rng.random(m))
    phi_1_hat = 1.2 * np.r_[J_true, B_true] * (1 + 0.05 * rng.normal(size=2 * m))
    zero = np.zeros(m)
    f_d = ref.step2(tsig, q, theta, zero, w, phi_r_hat, phi_1_hat, zero, zero, zero, prm)["f_d"]
    target = f_d + 0.02 * rng.normal(size=m)           # η_f of a few 1e-2 N
    l = target / prm.k1
    for _ in range(60):                                # Newton on f_t(l) = target (cubic law)
        f, fp, _ = ref.tendon_law(l, prm)
        l = l - (f - target) / fp
    f_t = ref.tendon_law(l, prm)[0]
    eps0 = np.r_[theta + 1e-3 * rng.normal(size=m), 0.3 * rng.normal(size=m)]
    eps1 = np.r_[1e-5 * rng.normal(size=m), -theta + 1e-3 * rng.normal(size=m)]
    eps2 = np.r_[f_t / prm.kf2 + 1e-6 * rng.normal(size=m),
                 prm.kf1 * f_t / prm.kf2 + 1e-2 * rng.normal(size=m)]
    u_L = ref.step2(**ref.step2_args(tsig, q, theta, l, w, phi_r_hat, phi_1_hat,
                                     eps0, eps1, eps2, prm))["u_L"]
    v0 = np.r_[1e-6 * rng.normal(size=m), u_L + 1e-3 * rng.normal(size=m)]
    args = dict(tsig=tsig, q=q, theta=theta, l=l, w=w, phi_r_hat=phi_r_hat, phi_1_hat=phi_1_hat,
                eps0=eps0, eps1=eps1, eps2=eps2, v0=v0, prm=prm)
    r2_tilde = 1e-3 * rng.normal(size=m)
    thetadot = ref.theta_dot_31(eps0, eps1, eps2, v0, theta, r2_tilde, J_true, B_true, prm.R_a)
    truth = dict(J=J_true, B=B_true, phi_1=np.r_[J_true, B_true],
                 phi_2=np.r_[1 / J_true, B_true / J_true],
                 phi_2_hat=1.2 * np.r_[1 / J_true, B_true / J_true],
                 qdot=tsig.qd_d + 0.2 * rng.normal(size=n), thetadot=thetadot,
                 r2_tilde=r2_tilde)
    return args, truth


def s2args(args):
    return ref.step2_args(**{k: v for k, v in args.items() if k != "v0"})


def all_directions(args):
    """The 1 + n + m tangents of [D7.1] used by udot_L_parts."""
    prm = args["prm"]
    kt = ref.known_tangent(**{k: v for k, v in args.items() if k != "v0"})
    return ([("known", kt)]
            + [(f"eta{i}", ref.eta_tangent(i, args["tsig"], prm)) for i in range(prm.n)]
            + [(f"theta{j}", ref.theta_tangent(j, prm)) for j in range(prm.m)])


CASES = [(0, "none"), (0, "constant"), (0, "smooth"), (1, "none"), (1, "smooth")]


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("law,pretension", CASES)
def test_complex_step_matches_central_fd(law, pretension):
    """Complex step (h = 1e-30) vs a 4th-order central difference (h = 1e-5 along the tangent).

    Tolerance: the FD error is truncation h⁴|f⁽⁵⁾|/30 plus round-off ~ε|f|/h. The sharpest
    nonlinearity on the rig is the smooth pretension: along the known direction the softmax
    argument βs moves by ≈ 150 per unit step, so truncation ≈ (150 h)⁴ ≈ 5e-12; round-off is
    ≈ 2e-16/1e-5 ≈ 2e-11 of |f|. We allow 1e-7 of max|∂f| plus 1e-9 of max|f| (≥ 50× margin);
    measured: ≤ 5e-11 relative on u_L over all 6 directions and all cases.
    """
    args, _ = make_rig(seed=1, law=law, pretension=pretension)
    a2 = s2args(args)
    f0 = ref.step2(**a2)
    worst_uL = 0.0
    for name, tan in all_directions(args):
        cs = ref.directional(ref.step2, a2, tan)
        fd = ref.directional(ref.step2, a2, tan, h=1e-5, method="central4")
        for key in STEP2_OUTPUTS:
            err = np.max(np.abs(cs[key] - fd[key]))
            tol = 1e-7 * np.max(np.abs(cs[key])) + 1e-9 * np.max(np.abs(f0[key]))
            assert err <= tol, (name, key, err, tol)
        worst_uL = max(worst_uL, rel(cs["u_L"], fd["u_L"]))
    assert worst_uL < 1e-8
    print(f"\n[{law=}, {pretension=}] complex step vs central4 FD on u_L: {worst_uL:.1e}")


def test_complex_step_matches_plain_central_fd():
    """The same with the plain 2nd-order central difference, h = 1e-6 (error ~ (150 h)² ≈ 2e-8)."""
    for law, pretension in CASES:
        args, _ = make_rig(seed=2, law=law, pretension=pretension)
        a2 = s2args(args)
        for name, tan in all_directions(args):
            cs = ref.directional(ref.step2, a2, tan)["u_L"]
            fd = ref.directional(ref.step2, a2, tan, h=1e-6, method="central")["u_L"]
            assert rel(fd, cs) < 1e-6, (law, pretension, name, rel(fd, cs))


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_forms_match_complex_step(seed):
    """derivation.md §7.3 (linear tendons, no pretension) vs the complex-step path, ≤ 1e-10."""
    args, truth = make_rig(seed=seed, law=0, pretension="none")
    parts = ref.udot_L_parts(**args, phi_2_hat=truth["phi_2_hat"])
    cf = ref.closed_forms_base(**args)
    worst = {}
    for key in ("u_L", "eta_f", "Omega1", "K_f", "Omega2", "Omega3", "Omega4", "W2",
                "U_theta_star"):
        worst[key] = rel(parts[key], cf[key])
    # the single partial derivatives, each by its own complex step
    a2, prm, n, m, p = s2args(args), args["prm"], N_LINK, M_TEND, P_PAR

    def jac(tangent_of):
        return np.column_stack([ref.directional(ref.step2, a2, tangent_of(i))["u_L"]
                                for i in range(tangent_of.size)])

    def cols(size, fn):
        fn.size = size
        return fn

    worst["U_q_star"] = rel(jac(cols(n, lambda i: {"q": np.eye(n)[i], "l": prm.J_j[:, i]})),
                            cf["U_q_star"])
    worst["U_w"] = rel(jac(cols(n, lambda i: {"w": np.eye(n)[i]})), cf["U_w"])
    worst["U_phi_r"] = rel(jac(cols(p, lambda i: {"phi_r_hat": np.eye(p)[i]})), cf["U_phi_r"])
    dt = ref.directional(ref.step2, a2, {"tsig": args["tsig"].time_tangent()})
    worst["U_t"] = rel(dt["u_L"], cf["U_t"])
    worst["Kf_dot"] = rel(dt["K_f"], cf["Kf_dot"])
    assert max(worst.values()) <= 1e-10, worst
    print("\nclosed forms vs complex step:", {k: f"{v:.0e}" for k, v in worst.items()})


def test_closed_forms_refuse_general_case():
    args, _ = make_rig(law=1, pretension="smooth")
    with pytest.raises(ValueError):
        ref.closed_forms_base(**args)


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["none", "constant", "smooth"])
def test_pretension_map(mode):
    """J_jᵀ f_d = g, J_jᵀ D = I_n, f_d ≥ λ0 N ("smooth"), D = ∂Φ/∂g (FD and complex step)."""
    args, _ = make_rig(pretension=mode)
    prm = args["prm"]
    rng = np.random.default_rng(7)
    worst = dict(JtPhi=0.0, JtD=0.0, D_fd=0.0, D_cs=0.0)
    for scale in (0.1, 1.0, 10.0, 100.0, 1000.0):           # |g| up to ~1e3 N m
        for _ in range(20):
            g = scale * rng.normal(size=N_LINK)
            f_d, D, lam = ref.pretension_map(g, prm)
            worst["JtPhi"] = max(worst["JtPhi"], rel(prm.J_j.T @ f_d, g))
            worst["JtD"] = max(worst["JtD"], np.max(np.abs(prm.J_j.T @ D - np.eye(N_LINK))))
            if mode == "smooth":
                assert np.all(f_d >= prm.lambda0 * prm.N - 1e-9 * np.max(np.abs(f_d)))
                # log-sum-exp is between max and max + ln(m)/β
                smax = np.max(-(prm.P @ g) / prm.N)
                assert smax - 1e-9 <= lam - prm.lambda0 <= smax + np.log(M_TEND) / prm.beta + 1e-9
            elif mode == "constant":
                assert np.allclose(f_d - prm.P @ g, prm.lambda0 * prm.N, rtol=0, atol=1e-10 * scale)
                assert np.array_equal(D, prm.P)
            else:
                assert np.allclose(f_d, prm.P @ g, rtol=0, atol=0) and np.array_equal(D, prm.P)
            h = 1e-6 * max(1.0, scale)
            D_fd = np.column_stack([(ref.pretension_map(g + h * np.eye(N_LINK)[i], prm)[0]
                                     - ref.pretension_map(g - h * np.eye(N_LINK)[i], prm)[0]) / (2 * h)
                                    for i in range(N_LINK)])
            D_cs = np.column_stack([np.imag(ref.pretension_map(g + 1e-30j * np.eye(N_LINK)[i],
                                                                prm)[0]) / 1e-30
                                    for i in range(N_LINK)])
            worst["D_fd"] = max(worst["D_fd"], rel(D_fd, D))
            worst["D_cs"] = max(worst["D_cs"], rel(D_cs, D))
    assert worst["JtPhi"] < 1e-12 and worst["JtD"] < 1e-12, worst
    assert worst["D_fd"] < 1e-6 and worst["D_cs"] < 1e-13, worst
    print(f"\n[{mode}]", {k: f"{v:.0e}" for k, v in worst.items()})


def test_paper_pretension_can_push():
    """Without pretension (the paper's f_d = P g) some tendon must push for some g."""
    args, _ = make_rig(pretension="none")
    g = np.array([1.0, 0.0])
    assert np.min(ref.pretension_map(g, args["prm"])[0]) < 0
    assert np.min(ref.pretension_map(-g, args["prm"])[0]) < 0


# ---------------------------------------------------------------------------------------------
def true_tangent(args, truth):
    """ξ̇ along the TRUE vector field, built from plant quantities (q̇, θ̇, J, B), not from the
    decomposition: returns (tangent for step2, η, r̃2, dict of filter derivatives)."""
    prm, tsig, m = args["prm"], args["tsig"], M_TEND
    base = ref.step2(**s2args(args))
    qdot, thetadot = truth["qdot"], truth["thetadot"]
    J, B = truth["J"], truth["B"]
    eta = base["qdot_k"] - qdot                                        # (5), [D2.1]
    # r̃2 from its definition (29)-(30) with r2 = θ̇ + J⁻¹Bθ (23)
    eps0, eps1, eps2, v0 = args["eps0"], args["eps1"], args["eps2"], args["v0"]
    r2 = thetadot + B / J * args["theta"]
    r2_tilde = r2 - eps0[m:] + (B * eps1[m:] + prm.R_a * eps2[m:] - v0[m:]) / J
    filt = ref.filters_rhs(args["theta"], base["f_t"], np.zeros(m), eps0, eps1, eps2, v0,
                           prm.kf1, prm.kf2)                           # τ_a does not enter u_L
    tan = {"tsig": tsig.time_tangent(), "q": qdot, "theta": thetadot,
           "l": prm.J_j @ qdot + prm.R_a * thetadot,                   # (3)
           "w": ref.w_dot(base["e"], args["w"], prm),                  # (20)
           "phi_r_hat": prm.Gamma * (tsig.Y_d.T @ eta),                # (14)
           "phi_1_hat": base["phi_1_hat_dot"],                         # (44)
           "eps02": filt["eps0"][m:], "eps12": filt["eps1"][m:], "eps22": filt["eps2"][m:]}
    return tan, eta, r2_tilde


@pytest.mark.parametrize("law,pretension", CASES)
def test_closed_loops_45_47_51_at_random_states(law, pretension):
    """Exact derivatives along the true vector field vs (45) (corrected sign), (47), (51), V̇3.

    Also: (31) θ̇ = ε02 + r̃2 + Θφ2, and the paper's printed "+JΩ1η" in (45) is wrong.
    """
    args, truth = make_rig(seed=3, law=law, pretension=pretension)
    prm, m = args["prm"], M_TEND
    parts = ref.udot_L_parts(**args, phi_2_hat=truth["phi_2_hat"])
    tan, eta, r2t = true_tangent(args, truth)
    d = ref.directional(ref.step2, s2args(args), tan)
    J, phi_2 = truth["J"], truth["phi_2"]

    # (30) and (31) agree: r̃2 recovered from (30) is the one θ̇ was built with by (31)
    assert rel(r2t, truth["r2_tilde"]) < 1e-9
    assert rel(parts["Theta"] @ phi_2 + args["eps0"][m:] + r2t, truth["thetadot"]) < 1e-12
    # [D7.1]: u̇_L = U_known − Ω3 η − Ω4 r̃2 − W2 φ2
    udot = parts["U_known"] - parts["Omega3"] @ eta - parts["Omega4"] @ r2t - parts["W2"] @ phi_2
    assert rel(udot, d["u_L"]) < 1e-12, rel(udot, d["u_L"])
    # (45) corrected: J η̇_f = −K_f η_f + W1 φ̃1 − J Ω1 η + J F'R_a r̃2 + F'R_a η_L
    FR, eta_f, eta_L = parts["FR"], parts["eta_f"], parts["eta_L"]
    phi1_tilde = truth["phi_1"] - args["phi_1_hat"]
    JOm1eta = J * (parts["Omega1"] @ eta)
    rhs45 = (-parts["K_f"] * eta_f + parts["W1"] @ phi1_tilde - JOm1eta + J * FR * r2t
             + FR * eta_L)
    lhs45 = J * d["eta_f"]
    r45 = rel(rhs45, lhs45)
    assert r45 < 1e-10, r45
    assert rel(rhs45 + 2 * JOm1eta, lhs45) > 1e-3           # the printed "+ J Ω1 η" of (40), (45)
    # (47) and (51) with τ_a of (48): η̇_L = v̇02 − u̇_L, v̇02 = −kf2 v01 + τ_a (27)
    tau_a = parts["tau_a"]
    etaL_dot = -prm.kf2 * args["v0"][:m] + tau_a - d["u_L"]
    rhs47 = (parts["Omega2"] + parts["W2"] @ phi_2 + parts["Omega3"] @ eta
             + parts["Omega4"] @ r2t + tau_a)
    phi2_tilde = phi_2 - truth["phi_2_hat"]
    rhs51 = (-parts["K_L"] * eta_L + parts["W2"] @ phi2_tilde + parts["Omega3"] @ eta
             + parts["Omega4"] @ r2t - FR * eta_f)
    r47, r51 = rel(rhs47, etaL_dot), rel(rhs51, etaL_dot)
    assert r47 < 1e-10 and r51 < 1e-10, (r47, r51)
    # V3 of (69): V̇3 = −K_f‖η_f‖² − η_fᵀJΩ1η + η_fᵀJF'R_a r̃2 − K_L‖η_L‖² + η_Lᵀ(Ω3η + Ω4r̃2)
    V3dot = (eta_f @ lhs45 + eta_L @ etaL_dot
             - phi1_tilde @ (parts["phi_1_hat_dot"] / prm.Gamma1)
             - phi2_tilde @ (parts["phi_2_hat_dot"] / prm.Gamma2))
    V3dot_D81 = (-parts["K_f"] * eta_f @ eta_f - eta_f @ JOm1eta + eta_f @ (J * FR * r2t)
                 - parts["K_L"] * eta_L @ eta_L + eta_L @ (parts["Omega3"] @ eta
                                                            + parts["Omega4"] @ r2t))
    scale = max(abs(eta_f @ lhs45), abs(eta_L @ etaL_dot))
    assert abs(V3dot - V3dot_D81) < 1e-10 * scale
    print(f"\n[{law=}, {pretension=}] (45) {r45:.0e}  (47) {r47:.0e}  (51) {r51:.0e}  "
          f"printed (45) off by {rel(rhs45 + 2 * JOm1eta, lhs45):.1e}")


def test_udot_L_independent_of_v0_and_phi2():
    """u_L depends on neither v0 nor φ̂2 ([D7.1]): no algebraic loop through τ_a."""
    args, truth = make_rig()
    a = ref.udot_L_parts(**args, phi_2_hat=truth["phi_2_hat"])
    args2 = dict(args, v0=args["v0"] + 1.0)
    b = ref.udot_L_parts(**args2, phi_2_hat=2 * truth["phi_2_hat"])
    for key in ("u_L", "Omega3", "Omega4", "U_known"):
        assert np.array_equal(a[key], b[key])


def test_observer_error_33():
    """r̃̇ = A0 r̃ (33) at a random state: r from the actuator dynamics (2), r̂ from (28)."""
    rng = np.random.default_rng(5)
    m, kf1, kf2 = M_TEND, 1000.0, 2.5e5
    J, B, R_a = 1e-4 * (1 + rng.random(m)), 1e-3 * (1 + rng.random(m)), 0.01 * np.ones(m)
    theta, thetadot = rng.normal(size=m), rng.normal(size=m)
    f_t, tau_a = 20 + rng.normal(size=m), 0.2 * rng.normal(size=m)
    eps0, eps1, eps2, v0 = (rng.normal(size=2 * m) for _ in range(4))
    thetaddot = (tau_a - B * thetadot - R_a * f_t) / J                    # (2)
    r = np.r_[theta, thetadot + B / J * theta]                            # (23)
    r_dot = np.r_[thetadot, thetaddot + B / J * thetadot]

    def r_hat(e0, e1, e2, w0):                                            # (28)
        a1 = np.r_[-B / J, -B / J]
        a2 = np.r_[-R_a / J, -R_a / J]
        return e0 + a1 * e1 + a2 * e2 + np.r_[1 / J, 1 / J] * w0

    fdot = ref.filters_rhs(theta, f_t, tau_a, eps0, eps1, eps2, v0, kf1, kf2)   # (27)
    r_tilde = r - r_hat(eps0, eps1, eps2, v0)
    r_tilde_dot = r_dot - r_hat(fdot["eps0"], fdot["eps1"], fdot["eps2"], fdot["v0"])
    A0 = ref.A0_matrix(m, kf1, kf2)
    assert rel(r_tilde_dot, A0 @ r_tilde) < 1e-12
    assert np.all(np.linalg.eigvals(A0).real < 0)


def test_phi_r_21_sign():
    """(21) corrected (−∫Ẏ_dᵀe, + φ̂_r(0)) equals ∫(14); the printed "+∫Ẏ_dᵀe" does not.

    Smooth analytic e(t), e_f(t), Y_d(t); η = ė + α1 e + α2 e_f (5); Gauss-Legendre quadrature.
    """
    n, p, T = 2, 5, 1.3
    a1, a2 = 5.0, 10.0
    rng = np.random.default_rng(11)
    Gam = 0.1 * np.ones(p)
    A, W = rng.normal(size=(n, p)), rng.normal(size=(n, p))
    c, om = rng.normal(size=n), rng.normal(size=n)

    def Yd(t):
        return A * np.cos(W * t)

    def Yd_dot(t):
        return -A * W * np.sin(W * t)

    def e(t):
        return c * np.sin(om * t + 0.4)

    def e_dot(t):
        return c * om * np.cos(om * t + 0.4)

    def e_f(t):
        return 0.1 * c * t ** 2

    x, wq = np.polynomial.legendre.leggauss(60)
    ts, wq = 0.5 * T * (x + 1), 0.5 * T * wq

    def integral(fn):
        return sum(wi * fn(ti) for ti, wi in zip(ts, wq))

    phi0 = rng.normal(size=p)
    phi_14 = phi0 + Gam * integral(lambda t: Yd(t).T @ (e_dot(t) + a1 * e(t) + a2 * e_f(t)))
    I_a = integral(lambda t: Yd(t).T @ (a1 * e(t) + a2 * e_f(t)))
    I_b = integral(lambda t: Yd_dot(t).T @ e(t))
    phi_21 = ref.phi_r_hat_21(phi0, Gam, I_a, I_b, Yd(T), e(T), Yd(0.0), e(0.0))
    assert rel(phi_21 - phi0, phi_14 - phi0) < 1e-12
    phi_printed = Gam * (I_a + Yd(T).T @ e(T) - Yd(0.0).T @ e(0.0) + I_b)   # (21) as printed
    assert rel(phi_printed, phi_14 - phi0) > 1e-2


# ---------------------------------------------------------------------------------------------
def chain_urdf(lengths, masses, radius=0.02, damping=0.05):
    """Planar serial chain in the x-z plane: joint axes y, links along x, solid cylinders."""
    out = ['<?xml version="1.0"?>', '<robot name="chain">', '<link name="base"/>']
    parent, x0 = "base", 0.0
    for i, (L, mass) in enumerate(zip(lengths, masses)):
        i_ax = 0.5 * mass * radius ** 2
        i_tr = mass * (3 * radius ** 2 + L ** 2) / 12
        out.append(
            f'<joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="{x0} 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>'
            f'<limit lower="-10" upper="10" effort="100" velocity="100"/>'
            f'<dynamics damping="{damping}"/></joint>'
            f'<link name="l{i}"><inertial><origin xyz="{L / 2} 0 0" rpy="0 0 0"/>'
            f'<mass value="{mass}"/><inertia ixx="{i_ax}" ixy="0" ixz="0" iyy="{i_tr}" iyz="0" '
            f'izz="{i_tr}"/></inertial></link>')
        parent, x0 = f"l{i}", L
    out.append("</robot>")
    return "\n".join(out)


def chi_states(rng, n):
    q_d, qd_d, qdd_d = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    q = q_d - 0.3 * rng.normal(size=n)
    qdot = qd_d + 0.5 * rng.normal(size=n)
    e_f = 0.2 * rng.normal(size=n)
    return q, qdot, q_d, qd_d, qdd_d, e_f


def test_chi_erratum_2():
    """χ: corrected compact form [D3] = definition (7) with the true q̈; (8) as printed is not;
    (8) with F_d q̇ (instead of F_d q̇_d) and the Christoffel V_m is."""
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromXML(chain_urdf([0.3, 0.25], [1.0, 0.6]))
    data = model.createData()
    n, m = model.nv, M_TEND
    F_d = np.array(model.damping)                     # 0.05 N m s from <dynamics damping>
    al1, al2, al3, k, Ks = 5.0, 10.0, 5.0, 1.5, 10.0
    rng = np.random.default_rng(0)
    worst = dict(compact=0.0, fixed=0.0, printed=np.inf, pin_vs_christoffel=0.0, eq16=0.0)
    for _ in range(20):
        q, qdot, q_d, qd_d, qdd_d, e_f = chi_states(rng, n)
        f_t = 20 + 10 * rng.normal(size=m)
        chi_def = ref.chi_from_dynamics(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, f_t, J_J,
                                        F_d, al1, al2, al3, k)
        chi_c = ref.chi_compact(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, al1, al2, al3)
        chi_fix = ref.chi_paper(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, al1, al2, al3,
                                fd_fix=True)
        chi_pr = ref.chi_paper(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, al1, al2, al3)
        worst["compact"] = max(worst["compact"], rel(chi_c, chi_def))
        worst["fixed"] = max(worst["fixed"], rel(chi_fix, chi_def))
        worst["printed"] = min(worst["printed"], rel(chi_pr, chi_def))
        # and the printed (8) misses exactly F_d(q̇ − q̇_d) = F_d(α1 e + α2 e_f − η)
        worst["printed_minus_Fd"] = max(worst.get("printed_minus_Fd", 0.0),
                                        rel(chi_pr + F_d * (qdot - qd_d), chi_def))
        x = rng.normal(size=n)
        worst["pin_vs_christoffel"] = max(worst["pin_vs_christoffel"], rel(
            ref.coriolis_matrix(model, data, q, x, "pinocchio"),
            ref.coriolis_matrix(model, data, q, x, "christoffel")))
        # (16) follows: with f_t = f_d + η_f and J_jᵀ f_d = g (any pretension),
        # M η̇ = −V_m η + (τ_d − Ŷ) − α2 k M η + χ + J_jᵀ η_f + k K_s e_f − K_s e, Ŷ := Y_d φ̂_r.
        e = q_d - q
        eta = qd_d - qdot + al1 * e + al2 * e_f
        Yhat = rng.normal(size=n)
        prm = make_rig(pretension="smooth")[0]["prm"]
        g = -Yhat + k * Ks * e_f - Ks * e
        f_d = ref.pretension_map(g, prm)[0]
        eta_f = f_t - f_d
        M = ref.mass_matrix(model, data, q)
        nle = np.array(pin.nonLinearEffects(model, data, q, qdot))
        qdd = np.linalg.solve(M, -J_J.T @ f_t - nle - F_d * qdot)
        eta_dot = qdd_d - qdd + al1 * (qd_d - qdot) + al2 * (-al3 * e_f + al2 * e - k * eta)
        tau_d = ref.desired_torque(model, data, q_d, qd_d, qdd_d, F_d)
        V = ref.coriolis_matrix(model, data, q, qdot)
        rhs16 = (-V @ eta + (tau_d - Yhat) - al2 * k * M @ eta + chi_c + J_J.T @ eta_f
                 + k * Ks * e_f - Ks * e)
        worst["eq16"] = max(worst["eq16"], rel(rhs16, M @ eta_dot))
    assert worst["compact"] < 1e-12 and worst["fixed"] < 1e-12 and worst["eq16"] < 1e-12, worst
    assert worst["printed"] > 1e-4, worst            # F_d(α1e + α2e_f − η) is missing in (8)
    assert worst["printed_minus_Fd"] < 1e-12, worst
    assert worst["pin_vs_christoffel"] < 1e-12, worst
    print("\nchi:", {k_: f"{v:.1e}" for k_, v in worst.items()})


def test_chi_needs_christoffel():
    """Second half of erratum 2: (8) rewrites V_m(q, s)q̇_d as V_m(q, q̇_d)s, which needs the
    Christoffel V_m. On 3 links, V' = V_c + S(q̇) with S(x) = c [x]× (skew, S(x) x = 0) is
    another valid factorisation (V' q̇ = V_c q̇, Ṁ − 2V' skew): the compact χ still equals the
    definition (7) with V', the F_d-fixed (8) with V' does not."""
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromXML(chain_urdf([0.3, 0.25, 0.2], [1.0, 0.6, 0.4]))
    data = model.createData()
    n = model.nv
    F_d = np.array(model.damping)
    J_j3 = 0.02 * np.array([[1.0, 0, 0], [-1, 1, 0], [0, -1, 1], [0, 0, -1]])
    al1, al2, al3, k = 5.0, 10.0, 5.0, 1.5

    def V_alt(q, x):
        cross = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
        return ref.christoffel_matrix(model, data, q, x) + 0.05 * cross

    rng = np.random.default_rng(3)
    worst_compact, best_paper = 0.0, np.inf
    for _ in range(10):
        q, qdot, q_d, qd_d, qdd_d, e_f = chi_states(rng, n)
        f_t = 20 + 10 * rng.normal(size=4)
        chi_def = ref.chi_from_dynamics(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, f_t, J_j3,
                                        F_d, al1, al2, al3, k, V_m=V_alt)
        chi_c = ref.chi_compact(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, al1, al2, al3,
                                V_m=V_alt)
        chi_fix = ref.chi_paper(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d, al1, al2, al3,
                                V_m=V_alt, fd_fix=True)
        chi_fix_c = ref.chi_paper(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, F_d,
                                  al1, al2, al3, fd_fix=True)
        chi_def_c = ref.chi_from_dynamics(model, data, q, qdot, q_d, qd_d, qdd_d, e_f, f_t,
                                          J_j3, F_d, al1, al2, al3, k)
        worst_compact = max(worst_compact, rel(chi_c, chi_def), rel(chi_fix_c, chi_def_c))
        best_paper = min(best_paper, rel(chi_fix, chi_def))
        # V_alt is a valid factorisation: same Coriolis vector, Ṁ − 2V' skew
        Md = np.einsum("jab,j->ab", ref.mass_matrix_derivative(model, data, q), qdot)
        S = Md - 2 * V_alt(q, qdot)
        assert np.max(np.abs(S + S.T)) < 1e-12
        assert rel(V_alt(q, qdot) @ qdot, ref.christoffel_matrix(model, data, q, qdot) @ qdot) < 1e-12
    assert worst_compact < 1e-12 and best_paper > 1e-3, (worst_compact, best_paper)
    print(f"\nchi, 3 links, V' = V_c + S: compact/Christoffel {worst_compact:.1e}, "
          f"F_d-fixed (8) with V' off by ≥ {best_paper:.1e}")


def test_pinocchio_coriolis_is_christoffel():
    """Pinocchio 4's computeCoriolisMatrix equals the Christoffel V_m on fixed-base chains
    (planar 2-link and the spatial 6-dof sample manipulator), so it is symmetric in the
    sense V_m(q, x) y = V_m(q, y) x; and V_m(q, q̇) q̇ = C-terms, Ṁ − 2V_m skew."""
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(4)
    for model in (pin.buildModelFromXML(chain_urdf([0.3, 0.25], [1.0, 0.6])),
                  pin.buildSampleModelManipulator()):
        data = model.createData()
        n = model.nv
        for _ in range(5):
            q = pin.randomConfiguration(model) if model.nq == 6 else rng.normal(size=n)
            x, y = rng.normal(size=n), rng.normal(size=n)
            Vp = ref.coriolis_matrix(model, data, q, x, "pinocchio")
            Vc = ref.christoffel_matrix(model, data, q, x)
            assert rel(Vp, Vc) < 1e-12
            assert rel(Vc @ y, ref.christoffel_matrix(model, data, q, y) @ x) < 1e-12
            c_terms = (np.array(pin.nonLinearEffects(model, data, q, x))
                       - np.array(pin.computeGeneralizedGravity(model, data, q)))
            assert rel(Vc @ x, c_terms) < 1e-12
            dM = ref.mass_matrix_derivative(model, data, q)
            h = 1e-6
            for j in range(n):                      # ∂M/∂q_j vs central FD of CRBA
                dq = h * np.eye(n)[j]
                dM_fd = (ref.mass_matrix(model, data, pin.integrate(model, q, dq))
                         - ref.mass_matrix(model, data, pin.integrate(model, q, -dq))) / (2 * h)
                assert np.max(np.abs(dM_fd - dM[j])) < 1e-8 * np.max(np.abs(dM))
            Md = np.einsum("jab,j->ab", dM, x)
            S = Md - 2 * Vc
            assert np.max(np.abs(S + S.T)) < 1e-12 * np.max(np.abs(Md))
