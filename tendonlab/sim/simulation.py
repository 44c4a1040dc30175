"""The closed-loop simulation: plant (1)-(3) + the paper's controller, integrated by RK4.

:class:`Simulation` owns all mutable state. The CLI, the Python API
(:func:`tendonlab.simulate`) and the dashboard's runner all drive this one class.
"""
from __future__ import annotations

from dataclasses import dataclass
from collections import deque
from concurrent.futures import ThreadPoolExecutor
import math
import warnings

import numpy as np

from ..control import kernel as K
from ..errors import DivergenceError, PresetError
from ..model.arm import Arm
from ..model.elastic import law_params, tension_to_elongation_many, tendon_law
from ..model.routing import Routing
from ..trajectory import DesiredTrajectory
from . import integrator as I
from .layout import Layout
from .signals import SignalSource

LOG_DT = 1e-3   # [s] default logging interval of simulated time

# One worker computes the time-only signals of the next chunk while the compiled loop
# (which releases the GIL) integrates the current one: the second core hides their cost.
_PREFETCH = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tendonlab-signals")


@dataclass(frozen=True)
class Snapshot:
    """Copies of the current values, for display."""

    t: float
    q: np.ndarray
    q_d: np.ndarray
    e: np.ndarray
    theta: np.ndarray
    tension: np.ndarray
    tau_a: np.ndarray
    eta_f: np.ndarray
    eta_L: np.ndarray
    phi_r_hat: np.ndarray
    phi_r: np.ndarray
    phi_1_hat: np.ndarray
    phi_1: np.ndarray
    phi_2_hat: np.ndarray
    phi_2: np.ndarray
    K_f: float
    K_L: float
    V: float


def _positive_finite(kind: str, name: str, value) -> float:
    """A live gain or adaptation rate must be a positive finite number."""
    value = float(value)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{kind} {name} must be a positive finite number, got {value!r}")
    return value


def _regressor_columns(arm: Arm, rng_seed: int = 0) -> np.ndarray:
    """Columns of [Y, diag(v)] that are not identically zero (planar arms drop about half)."""
    rng = np.random.default_rng(rng_seed)
    acc = np.zeros(11 * arm.n)
    for _ in range(12):
        q, v, a = (rng.uniform(-3, 3, arm.n) for _ in range(3))
        acc = np.maximum(acc, np.abs(arm.regressor(q, v, a)).max(axis=0))
    return np.flatnonzero(acc > 1e-12 * acc.max())


class Simulation:
    """One closed-loop run of a preset.

    Parameters
    ----------
    preset : Preset
    log_dt : float
        Logging interval of simulated time [s] (rounded to whole steps).
    max_log_rows : int or None
        Keep at most this many logged rows (the oldest are dropped): bounded memory
        for a server that runs for hours. None keeps everything (headless runs).
    filter_offset : bool
        Offset the initial filter states so that r̃(0) ≠ 0 (derivation §5.4) --
        used by the test of (33).
    """

    def __init__(self, preset, *, log_dt: float = LOG_DT, max_log_rows: int | None = None,
                 filter_offset: bool = False, chunk_time: float = 0.25):
        self.preset = preset
        self.dt = float(preset.dt)
        self.arm = Arm(preset.urdf, preset.joints, payload_mass=preset.mismatch.payload_mass)
        self.routing = Routing(preset)
        self.n, self.m = self.arm.n, len(preset.tendons)
        n, m = self.n, self.m
        self.trajectory = DesiredTrajectory(preset.trajectory)
        self.cols = _regressor_columns(self.arm)
        self.p = p = len(self.cols)
        self.layout = Layout.make(n, m, p)
        self.filter_offset = filter_offset

        act = preset.actuators
        self.J = np.array(act.J, dtype=float)
        self.B = np.array(act.B, dtype=float)
        self.R_a = np.array(act.R_a, dtype=float)
        self.J_j = np.ascontiguousarray(self.routing.J_j, dtype=float)
        self.P = np.ascontiguousarray(self.routing.P, dtype=float)
        mode = preset.pretension.mode
        if mode != "none" and self.routing.N is None:
            raise PresetError(preset.file, "pretension.mode", mode,
                              "the routing has no positive null vector N with J_jᵀN = 0, "
                              "so no pretension can keep all tensions positive; use mode = \"none\"")
        self.N = (np.ascontiguousarray(self.routing.N, dtype=float) if self.routing.N is not None
                  else np.ones(m))
        self.law, self.k1, self.k3, self.pull_only = law_params(preset.elasticity)
        if self.pull_only:
            warnings.warn("pull-only tendons (slack at zero tension) lie outside the paper's theorem",
                          stacklevel=2)

        # true and estimated parameters
        self.phi_r_full = self.arm.phi_r(nominal=False)
        self.phi_r_nominal_full = self.arm.phi_r(nominal=True)
        self.phi_r = self.phi_r_full[self.cols]
        self.phi_1 = np.concatenate([self.J, self.B])               # φ1 = [J; B]
        self.phi_2 = np.concatenate([1.0 / self.J, self.B / self.J])  # φ2 = [1/J; B/J]

        self.chain = self.arm.chain()
        self.source = SignalSource(self.trajectory, self.arm, self.cols, self.dt,
                                   chunk_steps=max(8, int(round(chunk_time / self.dt))))
        self.log_every = max(1, int(round(log_dt / self.dt)))
        self.max_log_rows = max_log_rows

        # gains and adaptation, mutable between steps (set_gain / set_adaptation)
        self._gains = {name: float(getattr(preset.gains, name)) for name in K.GAIN_NAMES}
        ad = preset.adaptation
        self._adapt = {"Gamma": float(ad.Gamma), "Gamma1": float(ad.Gamma1), "Gamma2": float(ad.Gamma2)}
        self._frozen = bool(ad.frozen)

        # preallocated work arrays of the compiled loop (nothing is allocated per step)
        self.wk = K.make_workspace(n, m, p)
        self._loop = I.closed_loop_for(n, m, p)     # compiled for these sizes
        z = np.zeros
        self._small = (z(n), z(m), z(m), z(n), z(n), z(n), z(m))   # q, theta, f, v, tauj, qdd, tau_a
        self.npl = 2 * n + 2 * m
        nxp = self.npl + n + p
        lw = K.log_width(m, p)
        self._rk = (z((5, nxp)), z((5, self.layout.nc)), z(nxp), z(self.layout.nc), z(lw), z(lw))
        self.reset()
        from .diagnostics import current_fp, dt_check
        row = self._split_row(self._last_row)
        chk = dt_check(self, float(row["K_f"]), float(row["K_L"]), current_fp(self))
        self.dt_warning = None if chk.holds else (
            f"dt = {self.dt:g} s is too large for the controller's fast mode: {chk.detail}")
        if self.dt_warning:
            warnings.warn(self.dt_warning, stacklevel=2)

    # ---------------------------------------------------------------------------------------
    @property
    def gains(self) -> dict:
        return dict(self._gains)

    @property
    def adaptation(self) -> dict:
        return dict(self._adapt, frozen=self._frozen)

    def _pack(self):
        pr = self.preset
        gp = np.zeros(K.N_GP)
        for i, name in enumerate(K.GAIN_NAMES):
            gp[i] = self._gains[name]
        gp[K.G_LAMBDA0] = pr.pretension.lambda0
        gp[K.G_BETA] = pr.pretension.beta
        gp[K.G_PRETENSION] = K.PRETENSION_CODES[pr.pretension.mode]
        gp[K.G_LAW] = self.law
        gp[K.G_K1] = self.k1
        gp[K.G_K3] = self.k3
        self.gp = gp
        f = 0.0 if self._frozen else 1.0
        self.Gam = np.full(self.p, self._adapt["Gamma"] * f)
        self.Gam1 = np.full(2 * self.m, self._adapt["Gamma1"] * f)
        self.Gam2 = np.full(2 * self.m, self._adapt["Gamma2"] * f)

    def reset(self) -> None:
        """Back to the preset's initial state at t = 0."""
        pr = self.preset
        n, m, p, L = self.n, self.m, self.p, self.layout
        self._pack()
        self.step = 0
        self.diverged = False
        self.divergence: DivergenceError | None = None
        self._chunk = self.source.chunk(0)
        self._next = None                       # (step0, future) of the prefetched chunk
        x = L.empty()
        ch = self._chunk
        q0 = ch.qd[0] - np.asarray(pr.initial.e0, float)
        L.q(x)[:] = q0
        L.qdot(x)[:] = pr.initial.qdot0
        mis_l = 1.0 + pr.mismatch.link_percent / 100.0
        mis_a = 1.0 + pr.mismatch.actuator_percent / 100.0
        phi_r_hat0 = mis_l * self.phi_r_nominal_full[self.cols]
        e0 = ch.qd[0] - q0
        k = self._gains["k"]
        cl = L.ctrl
        xc = x[L.oc:L.oc + L.nc]
        xc[cl.w:cl.w + n] = k * e0                                     # e_f(0) = 0  (6)
        xc[cl.c:cl.c + p] = phi_r_hat0 - self.Gam * (ch.Y[0].T @ e0)   # (21): φ̂_r(0)
        xc[cl.phi1:cl.phi1 + 2 * m] = mis_a * self.phi_1
        xc[cl.phi2:cl.phi2 + 2 * m] = mis_a * self.phi_2
        # pre-position the actuators so that the tensions equal f_d(0) (η_f(0) = 0)
        g0 = -ch.Y[0] @ phi_r_hat0 - self._gains["Ks"] * e0
        f_d0 = self._phi_of_g(g0)
        l0 = np.zeros(m)
        tension_to_elongation_many(np.ascontiguousarray(f_d0, dtype=float), self.law, self.k1, self.k3, l0)
        theta0 = (l0 - self.J_j @ q0) / self.R_a
        L.theta(x)[:] = theta0
        L.thetadot(x)[:] = pr.initial.thetadot0
        # filters (27), parameter-free initialisation (derivation §5.4): r̃(0) = [0; θ̇(0)]
        e0f = xc[cl.eps0:cl.eps0 + 2 * m]
        e0f[:m] = theta0
        xc[cl.eps1 + m:cl.eps1 + 2 * m] = -theta0
        if self.filter_offset:
            e0f[:m] += 0.01
            e0f[m:] = 0.5
        L.phi_r14(x)[:] = phi_r_hat0
        self.xp, self.xc = self._split(x)
        self.phi_r_hat0 = phi_r_hat0
        self._log_x: deque[np.ndarray] = deque()
        self._log_c: deque[np.ndarray] = deque()
        self._log_t: deque[np.ndarray] = deque()
        self._undrained: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []   # since the last drain
        self._draining = getattr(self, "_draining", False)   # kept across reset()
        self._rows = 0
        self._dropped = 0
        self._last_row = None
        self._eval_current()

    def _split(self, x):
        """Full layout x -> (xp = [plant | truth], xc) as integrated."""
        L = self.layout
        return (np.ascontiguousarray(np.concatenate([x[:L.oc], x[L.ot:]])),
                np.ascontiguousarray(x[L.oc:L.ot]))

    @property
    def x(self) -> np.ndarray:
        """The full state in Layout order [plant | controller | truth] (a copy)."""
        return np.concatenate([self.xp[:self.npl], self.xc, self.xp[self.npl:]])

    def _kernel_args(self):
        ch = self.chain
        return (self.J_j, self.R_a, self.J, self.B, self.law, self.k1, self.k3, self.pull_only,
                ch.rot, ch.trans, ch.axis, ch.mass, ch.com, ch.inertia, ch.gravity, ch.damping,
                ch.work_vec, ch.work_mat,
                self.gp, self.Gam, self.Gam1, self.Gam2, self.P, self.N, self.wk) + self._small

    def _phi_of_g(self, g):
        """f_d = Φ(g) of (13) with the configured pretension (numpy; used for initialisation)."""
        pr = self.preset
        Pg = self.P @ g
        mode = pr.pretension.mode
        if mode == "none":
            return Pg
        if mode == "constant":
            return Pg + pr.pretension.lambda0 * self.N
        s = -Pg / self.N
        b = pr.pretension.beta
        smax = s.max()
        lam = pr.pretension.lambda0 + smax + math.log(np.exp(b * (s - smax)).sum()) / b
        return Pg + self.N * lam

    # ---------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step * self.dt

    def _chunk_for(self, step: int):
        """The signal chunk that covers ``step``; the next one is computed in the background."""
        ch = self._chunk
        if not (ch.step0 <= step < ch.step0 + ch.nsteps):
            nxt, self._next = self._next, None
            ch = nxt[1].result() if nxt is not None and nxt[0] == step else self.source.chunk(step)
            self._chunk = ch
        if self._next is None:
            s1 = ch.step0 + ch.nsteps
            self._next = (s1, _PREFETCH.submit(self.source.chunk, s1))
        return ch

    def advance(self, n_steps: int) -> int:
        """Integrate ``n_steps`` RK4 steps. Raises DivergenceError on a bad state."""
        if self.diverged:
            raise self.divergence
        L = self.layout
        done = 0
        lw = K.log_width(self.m, self.p)
        while done < n_steps:
            ch = self._chunk_for(self.step)
            k = min(n_steps - done, ch.step0 + ch.nsteps - self.step)
            j0 = 2 * (self.step - ch.step0)
            maxlog = k // self.log_every + 2
            log_x = np.empty((maxlog, L.size))
            log_c = np.empty((maxlog, lw))
            log_j = np.empty(maxlog, dtype=np.int64)
            steps, status, nlog = self._loop.rk4_block(
                self.xp, self.xc, j0, k, self.dt,
                ch.qd, ch.qd1, ch.qd2, ch.Y, ch.Yd, ch.Ydd, *self._kernel_args(), *self._rk,
                self.log_every, self.step, log_x, log_c, log_j)
            if nlog:
                self._append_log(log_x[:nlog], log_c[:nlog], (self.step + (log_j[:nlog] - j0) // 2) * self.dt)
            self.step += steps
            done += steps
            if status != I.OK:
                reason = ("a state became NaN or infinite" if status == I.NONFINITE else
                          "a state left any physically sensible range (|q| > 100 rad, "
                          "a speed > 1e5 rad/s or a tension > 1e7 N)")
                self.diverged = True
                self.divergence = DivergenceError(self.t, reason + "; the gains or the step dt are "
                                                  "likely unstable (see the Theory panel / dt check)")
                self._eval_current()
                raise self.divergence
        self._eval_current()
        return done

    def _append_log(self, lx, lc, lt):
        self._log_x.append(lx.copy())
        self._log_c.append(lc.copy())
        self._log_t.append(np.asarray(lt, float))
        if self._draining:                        # only once somebody drains (the dashboard)
            self._undrained.append((self._log_x[-1], self._log_c[-1], self._log_t[-1]))
        self._rows += len(lt)
        if self.max_log_rows is not None:
            while self._rows - len(self._log_t[0]) >= self.max_log_rows:
                r = len(self._log_t[0])
                self._log_x.popleft()
                self._log_c.popleft()
                self._log_t.popleft()
                self._rows -= r
                self._dropped += r

    def finish(self):
        """Log the current state (the end of a run), unless it is logged already."""
        if self._log_t and abs(self._log_t[-1][-1] - self.t) < 0.5 * self.dt:
            return
        self._append_log(self.x[None, :], self._last_row[None, :], np.array([self.t]))

    # ---------------------------------------------------------------------------------------
    def _eval_current(self):
        """Controller outputs at the current state (for snapshots)."""
        ch = self._chunk
        if not (ch.step0 <= self.step <= ch.step0 + ch.nsteps):
            ch = self._chunk = self.source.chunk(self.step)
        j = 2 * (self.step - ch.step0)
        row = np.zeros(K.log_width(self.m, self.p))
        self._loop.closed_loop_rhs(self.xp, self.xc, j,
                          ch.qd, ch.qd1, ch.qd2, ch.Y, ch.Yd, ch.Ydd, *self._kernel_args(),
                          np.zeros_like(self.xp), np.zeros_like(self.xc), row)
        self._last_row = row
        self._last_qd = ch.qd[j].copy()

    def _split_row(self, c):
        m, p = self.m, self.p
        return dict(tau_a=c[..., 0:m], eta_f=c[..., m:2 * m], eta_L=c[..., 2 * m:3 * m],
                    u_L=c[..., 3 * m:4 * m], f_d=c[..., 4 * m:5 * m], K_f=c[..., 5 * m], K_L=c[..., 5 * m + 1],
                    phi_r_hat=c[..., 5 * m + 2:5 * m + 2 + p])

    def tensions(self, X):
        """Tendon tensions f_t(l) [N] at states X (..., Layout.size), with the plant's law."""
        L = self.layout
        l = L.q(X) @ self.J_j.T + L.theta(X) * self.R_a
        flat = np.ascontiguousarray(l.reshape(-1))
        ff, ffp, ffpp = (np.zeros_like(flat) for _ in range(3))
        tendon_law(flat, self.law, self.k1, self.k3, self.pull_only, ff, ffp, ffpp)
        return ff.reshape(l.shape)

    def snapshot(self) -> Snapshot:
        L = self.layout
        x = self.x
        c = self._split_row(self._last_row)
        q = L.q(x).copy()
        from .diagnostics import lyapunov
        V = lyapunov(self, x[None, :], self._last_row[None, :], np.array([self.t]))["V"][0]
        return Snapshot(
            t=self.t, q=q, q_d=self._last_qd, e=self._last_qd - q, theta=L.theta(x).copy(),
            tension=self.tensions(x[None, :])[0], tau_a=c["tau_a"].copy(), eta_f=c["eta_f"].copy(),
            eta_L=c["eta_L"].copy(), phi_r_hat=c["phi_r_hat"].copy(), phi_r=self.phi_r.copy(),
            phi_1_hat=L.phi1(x).copy(), phi_1=self.phi_1.copy(), phi_2_hat=L.phi2(x).copy(),
            phi_2=self.phi_2.copy(), K_f=float(c["K_f"]), K_L=float(c["K_L"]), V=float(V))

    # ---------------------------------------------------------------------------------------
    def _logged(self, start: int = 0):
        if not self._log_t:
            lw = K.log_width(self.m, self.p)
            return np.zeros((0, self.layout.size)), np.zeros((0, lw)), np.zeros(0)
        X = np.concatenate(self._log_x)[start:]
        C = np.concatenate(self._log_c)[start:]
        T = np.concatenate(self._log_t)[start:]
        return X, C, T

    def drain_samples(self) -> dict:
        """Logged samples since the last drain (for live plots)."""
        self._draining = True
        pend, self._undrained = self._undrained, []
        if pend:
            X, C, T = (np.concatenate([c[i] for c in pend]) for i in range(3))
        else:
            X = np.zeros((0, self.layout.size))
            C = np.zeros((0, K.log_width(self.m, self.p)))
            T = np.zeros(0)
        return self._samples(X, C, T, diagnostics=False)

    def _samples(self, X, C, T, diagnostics: bool) -> dict:
        L = self.layout
        c = self._split_row(C)
        qd = self.trajectory.eval(T)[0] if len(T) else np.zeros((0, self.n))
        q = L.q(X)
        out = dict(t=T, q=q, q_d=qd, e=qd - q, theta=L.theta(X), tension=self.tensions(X),
                   tau_a=c["tau_a"], eta_f=c["eta_f"], eta_L=c["eta_L"], u_L=c["u_L"], f_d=c["f_d"],
                   K_f=c["K_f"], K_L=c["K_L"], phi_r_hat=c["phi_r_hat"],
                   phi_1_hat=L.phi1(X), phi_2_hat=L.phi2(X))
        if diagnostics:
            from .diagnostics import diagnostics as diag
            out.update(diag(self, X, C, T))
        return out

    def history(self):
        """The retained logged history as a :class:`tendonlab.sim.result.SimResult`."""
        from .result import SimResult
        X, C, T = self._logged()
        return SimResult.from_simulation(self, self._samples(X, C, T, diagnostics=True))

    # ---------------------------------------------------------------------------------------
    def set_gain(self, name: str, value: float) -> None:
        """Change a gain; takes effect at the next step. Call only between advance() calls."""
        if name not in self._gains:
            raise KeyError(f"unknown gain {name!r}; expected one of {', '.join(K.GAIN_NAMES)}")
        value = _positive_finite("gain", name, value)
        if name == "k":
            # (19)-(20) need a constant k: keep e_f continuous by re-basing w = e_f + k e
            e = self._last_qd - self.xp[:self.n]
            w = self.xc[:self.n]
            ef = w - self._gains["k"] * e
            w[:] = ef + value * e
        self._gains[name] = value
        self._pack()
        self._eval_current()

    def _rebase_phi_r(self, new_gamma: float):
        """Keep φ̂_r continuous when Γ changes: c := φ̂_r − Γ_new(Ia + Y_dᵀe − Ib)."""
        cl = self.layout.ctrl
        phr = self._split_row(self._last_row)["phi_r_hat"].copy()
        xc = self.xc
        xc[cl.Ia:cl.Ia + self.p] = 0.0
        xc[cl.Ib:cl.Ib + self.p] = 0.0
        ch = self._chunk
        j = 2 * (self.step - ch.step0)        # _eval_current made sure the chunk covers this step
        e = self._last_qd - self.xp[:self.n]
        xc[cl.c:cl.c + self.p] = phr - new_gamma * (ch.Y[j].T @ e)

    def set_adaptation(self, name: str, value: float) -> None:
        if name not in self._adapt:
            raise KeyError(f"unknown adaptation rate {name!r}; expected Gamma, Gamma1 or Gamma2")
        value = _positive_finite("adaptation rate", name, value)
        if name == "Gamma":
            self._rebase_phi_r(0.0 if self._frozen else value)
        self._adapt[name] = value
        self._pack()
        self._eval_current()

    def set_frozen(self, frozen: bool) -> None:
        frozen = bool(frozen)
        if frozen != self._frozen:
            self._rebase_phi_r(0.0 if frozen else self._adapt["Gamma"])
        self._frozen = frozen
        self._pack()
        self._eval_current()

    def current_preset(self):
        """The preset with the current gains and adaptation rates."""
        ov = {f"gains.{k}": v for k, v in self._gains.items()}
        ov.update({f"adaptation.{k}": v for k, v in self._adapt.items()})
        ov["adaptation.frozen"] = self._frozen
        return self.preset.replace(**ov)

    def gain_conditions(self):
        from .diagnostics import gain_conditions
        return gain_conditions(self)
