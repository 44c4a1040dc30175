"""Tendon routing: the constant routing matrix J_j, its pseudo-inverse P and the null vector N.

Conventions (spec, eq. (1)-(3)): tendon elongation l = J_j q + R_a theta, and the tendons act on
the links through -J_j^T f_t(l). For each crossing of tendon i over joint j with pulley radius
r [m] and side s = +1 or -1,

    J_j[i, j] = s * r        (0 where tendon i does not cross joint j),   J_j in R^{m x n} [m].

Derived quantities (derivation [D0] A1, A2):

* P = [J_j^T]^+ = J_j (J_j^T J_j)^{-1}  in R^{m x n}  [1/m], so J_j^T P = I_n. Needs rank(J_j) = n.
* N in R^m with N > 0 componentwise and J_j^T N = 0 (dimensionless, normalised to max_i N_i = 1):
  a pretension lambda0 N [N] changes no joint torque. None when no such vector exists.

Pure numpy (scipy only for the rare case of a null space of dimension > 1 where the simple
choice fails).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from tendonlab.errors import PresetError

if TYPE_CHECKING:  # pragma: no cover
    from tendonlab.presets import Preset, Tendon

__all__ = ["Routing", "routing_matrix"]

_RANK_RTOL = 1e-10      # singular values below this * s_max count as zero
_POSITIVE_TOL = 1e-9    # N entries (after normalising to max 1) must exceed this


def routing_matrix(joints: Sequence[str], tendons: Sequence["Tendon"]) -> np.ndarray:
    """J_j (m, n) [m] from the tendons' crossings: J_j[i, j] = side * radius."""
    col = {j: k for k, j in enumerate(joints)}
    J_j = np.zeros((len(tendons), len(joints)))
    for i, td in enumerate(tendons):
        for c in td.crossings:
            J_j[i, col[c.joint]] += c.side * c.radius
    return J_j


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


class Routing:
    """Routing of m tendons over n joints.

    Attributes (all read-only arrays):
        J_j: (m, n) routing matrix [m], eq. (1), (3).
        P:   (m, n) J_j (J_j^T J_j)^{-1} [1/m]; J_j^T P = I_n.
        N:   (m,) null vector of J_j^T, all entries > 0, max entry 1; or None if there is none.
        n, m, joints (names), tendon_names.

    ``Routing(preset)`` builds it from ``preset.joints`` and ``preset.tendons``.
    Raises :class:`PresetError` (key ``"tendons"``, value J_j) if rank(J_j) < n.
    """

    J_j: np.ndarray
    P: np.ndarray
    N: np.ndarray | None

    def __init__(self, preset: "Preset"):
        self._setup(routing_matrix(preset.joints, preset.tendons), preset.joints,
                    tuple(t.name for t in preset.tendons), preset.file)

    @classmethod
    def from_preset(cls, preset: "Preset") -> "Routing":
        """Same as ``Routing(preset)``."""
        return cls(preset)

    @classmethod
    def from_tendons(cls, joints: Sequence[str], tendons: Sequence["Tendon"],
                     file: Any = None) -> "Routing":
        """Routing from joint names and Tendon records (used while validating a preset)."""
        self = cls.__new__(cls)
        self._setup(routing_matrix(joints, tendons), tuple(joints),
                    tuple(t.name for t in tendons), file)
        return self

    @classmethod
    def from_matrix(cls, J_j: Any, file: Any = None) -> "Routing":
        """Routing from a given (m, n) matrix J_j [m]."""
        J = np.array(J_j, dtype=np.float64)
        if J.ndim != 2:
            raise PresetError(file, "tendons", J.tolist(), "J_j must be a 2-d (m, n) matrix")
        self = cls.__new__(cls)
        self._setup(J, tuple(f"q{k + 1}" for k in range(J.shape[1])),
                    tuple(f"t{i + 1}" for i in range(J.shape[0])), file)
        return self

    def _setup(self, J_j: np.ndarray, joints: tuple[str, ...], tendon_names: tuple[str, ...],
               file: Any) -> None:
        m, n = J_j.shape
        self.m, self.n = m, n
        self.joints = tuple(joints)
        self.tendon_names = tuple(tendon_names)
        s = np.linalg.svd(J_j, compute_uv=False) if J_j.size else np.zeros(0)
        tol = _RANK_RTOL * (s[0] if s.size else 0.0)
        rank = int(np.sum(s > tol)) if s.size and s[0] > 0 else 0
        self.rank = rank
        if rank < n:
            raise PresetError(
                file, "tendons", J_j.tolist(),
                f"routing matrix J_j ({m}x{n}) has rank {rank} < n = {n}: the tendons cannot "
                f"produce every joint torque (J_j^T must have full rank n, assumption A1)")
        self.J_j = _ro(J_j)
        # P = J_j (J_j^T J_j)^{-1}: solve instead of inverting
        self.P = _ro(np.linalg.solve(J_j.T @ J_j, J_j.T).T)
        self.N = None if m == n else _positive_null_vector(J_j)

    def __setstate__(self, state: dict[str, Any]) -> None:
        for v in state.values():
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
        self.__dict__.update(state)

    def __repr__(self) -> str:
        N = None if self.N is None else np.round(self.N, 6).tolist()
        return f"Routing(m={self.m}, n={self.n}, J_j={self.J_j.tolist()}, N={N})"


def _positive_null_vector(J_j: np.ndarray) -> np.ndarray | None:
    """N > 0 with J_j^T N = 0, max N = 1, or None (J_j has full column rank n < m)."""
    m, n = J_j.shape
    _, _, Vt = np.linalg.svd(J_j.T, full_matrices=True)   # J_j^T is (n, m)
    Z = Vt[n:].T                                          # (m, m - n) orthonormal null basis
    if Z.shape[1] == 1:
        v = Z[:, 0]
        v = v / v[np.argmax(np.abs(v))]                   # largest entry -> +1
    else:
        v = Z @ (Z.T @ np.ones(m))                        # projection of (1, ..., 1)
        if not np.all(v > _POSITIVE_TOL * np.max(np.abs(v), initial=0.0)):
            v = _max_min_null_vector(Z)
            if v is None:
                return None
        v = v / np.max(v)
    if not np.all(v > _POSITIVE_TOL):
        return None
    return _ro(v)


def _max_min_null_vector(Z: np.ndarray) -> np.ndarray | None:
    """argmax_c min_i (Z c)_i subject to -1 <= Z c <= 1 (a small LP), or None if the max is <= 0."""
    from scipy.optimize import linprog

    m, d = Z.shape
    # variables x = (c, t); maximise t  <=>  minimise -t
    cost = np.zeros(d + 1)
    cost[-1] = -1.0
    A = np.vstack([np.hstack([-Z, np.ones((m, 1))]),      # t - Z c <= 0
                   np.hstack([Z, np.zeros((m, 1))])])     # Z c <= 1
    b = np.concatenate([np.zeros(m), np.ones(m)])
    res = linprog(cost, A_ub=A, b_ub=b, bounds=[(None, None)] * d + [(None, 1.0)])
    if not res.success or res.x[-1] <= _POSITIVE_TOL:
        return None
    return Z @ res.x[:d]
