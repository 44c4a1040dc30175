"""Tendon elasticity laws f_t(l), elementwise, compiled with numba.

The tension of tendon i is f_i(l_i), a function of its elongation l_i alone (eq. (3):
l = J_j q + R_a theta, with l0 = 0). Two laws are implemented, selected by an integer
``law_code`` so that the numba kernels need no Python object:

* ``LAW_LINEAR = 0``:     f = k1 l                 (k1 = K)          f' = k1,            f'' = 0
* ``LAW_STIFFENING = 1``: f = k1 l + k3 l^3        (k1 > 0, k3 >= 0)  f' = k1 + 3 k3 l^2, f'' = 6 k3 l

``pull_only`` (a tendon cannot push) clamps f, f' and f'' to 0 wherever f_law(l) < 0, i.e. for
l < 0. This makes f_t non-smooth at l = 0 and f' = 0 for l < 0, so it is OUTSIDE the assumptions
of the paper's theorem (f' > 0); it is a what-if switch only.

Units: l [m], k1 [N/m], k3 [N/m^3], f [N], f' [N/m], f'' [N/m^2].
"""
from __future__ import annotations

import numba
from tendonlab._jit import HOT
import numpy as np

LAW_LINEAR = 0
LAW_STIFFENING = 1
LAW_CODES = {"linear": LAW_LINEAR, "stiffening": LAW_STIFFENING}


def law_params(elasticity):
    """(law_code, k1, k3, pull_only) for the numba kernels from a preset's Elasticity.

    ``elasticity`` has attributes ``law`` ("linear" | "stiffening"), ``K``, ``k1``, ``k3``,
    ``pull_only``. For "linear", k1 = K and k3 = 0 (the preset's k1/k3 are ignored).
    """
    law = elasticity.law
    if law not in LAW_CODES:
        raise ValueError(f"unknown elasticity law {law!r}; expected one of {sorted(LAW_CODES)}")
    if law == "linear":
        k1, k3 = float(elasticity.K), 0.0
    else:
        k1, k3 = float(elasticity.k1), float(elasticity.k3)
    return LAW_CODES[law], k1, k3, bool(elasticity.pull_only)


@numba.njit(**HOT, inline="always")
def tendon_law_scalar(l, law_code, k1, k3, pull_only):
    """(f, f', f'') of one tendon at elongation l [m]; see the module docstring."""
    if law_code == LAW_STIFFENING:
        l2 = l * l
        f = k1 * l + k3 * l2 * l
        fp = k1 + 3.0 * k3 * l2
        fpp = 6.0 * k3 * l
    else:
        f = k1 * l
        fp = k1
        fpp = 0.0
    if pull_only and f < 0.0:
        return 0.0, 0.0, 0.0
    return f, fp, fpp


@numba.njit(**HOT)
def tendon_law(l, law_code, k1, k3, pull_only, f, fp, fpp):
    """Elementwise f_t(l), F' = df/dl, F'' = d^2f/dl^2 into the preallocated arrays f, fp, fpp.

    l, f, fp, fpp: float64 arrays of length m. No allocation.
    """
    for i in range(l.shape[0]):
        a, b, c = tendon_law_scalar(l[i], law_code, k1, k3, pull_only)
        f[i] = a
        fp[i] = b
        fpp[i] = c


def tendon_energy(l, law_code, k1, k3, pull_only):
    """Tendon potential energy sum_i int_0^{l_i} f_i(s) ds [J] (numpy).

    For pull_only the integrand is max(f_law, 0), i.e. only stretched tendons (l > 0) store
    energy (k1 > 0, k3 >= 0 assumed, so f_law < 0 exactly where l < 0).
    """
    l = np.asarray(l, dtype=float)
    e = 0.5 * k1 * l**2
    if law_code == LAW_STIFFENING:
        e = e + 0.25 * k3 * l**4
    if pull_only:
        e = np.where(l > 0.0, e, 0.0)
    return float(np.sum(e))


@numba.njit(**HOT)
def tension_to_elongation(f, law_code, k1, k3):
    """Inverse of the (unclamped) law: the elongation l [m] with f_law(l) = f [N]. Scalar.

    Linear: l = f / k1. Stiffening: the real root of k3 l^3 + k1 l - f = 0 (monotone, odd),
    by Newton from max(|l|) <= min(|f|/k1, (|f|/k3)^(1/3)); the cubic is convex on the side of
    the root where Newton starts, so the iterates decrease monotonically to the root.
    With pull_only, tensions f <= 0 do not determine l; this returns the law's inverse anyway.
    """
    if law_code != LAW_STIFFENING or k3 == 0.0:
        return f / k1
    a = abs(f)
    if a == 0.0:
        return 0.0
    x = a / k1
    y = (a / k3) ** (1.0 / 3.0)
    if y < x:
        x = y
    for _ in range(60):
        x2 = x * x
        dx = (k3 * x2 * x + k1 * x - a) / (k1 + 3.0 * k3 * x2)
        x -= dx
        if abs(dx) <= 1e-15 * x:
            break
    return x if f > 0.0 else -x


@numba.njit(**HOT)
def tension_to_elongation_many(f, law_code, k1, k3, out_l):
    """Elementwise :func:`tension_to_elongation` into the preallocated array out_l."""
    for i in range(f.shape[0]):
        out_l[i] = tension_to_elongation(f[i], law_code, k1, k3)
