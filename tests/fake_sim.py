"""A cheap stand-in for :class:`tendonlab.sim.simulation.Simulation` (same API).

Dynamics: per joint a damped oscillator of the tracking error, e'' = -alpha1 k e - alpha2 e',
driven by a sinusoidal q_d; tendons and rotors follow from it. Gains ``kn1`` above
``unstable_kn1`` flip the sign of the restoring term, so the error grows until
``|e| > 1e3`` raises :class:`DivergenceError`. Instrumented for the runner tests: it
records every set_gain with the step count it happened at and flags calls made while
``advance`` is running (which must never happen).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from tendonlab.errors import DivergenceError
from tendonlab.sim.diagnostics import Condition
from tendonlab.sim.simulation import Snapshot

GAIN_NAMES = ("alpha1", "alpha2", "alpha3", "k", "Ks", "kf", "kL", "kn1", "kn2", "kn3",
              "kn4", "kn5", "kn6", "kf1", "kf2", "Jbar")
DEFAULT_GAINS = dict(alpha1=5.0, alpha2=10.0, alpha3=5.0, k=1.5, Ks=10.0, kf=1.0, kL=1.0,
                     kn1=2.0, kn2=2.0, kn3=2.0, kn4=2.0, kn5=2.0, kn6=2.0, kf1=1000.0,
                     kf2=2.5e5, Jbar=1.2e-4)


@dataclass(frozen=True)
class FakePreset:
    name: str = "fake"
    n: int = 2
    m: int = 3
    dt: float = 5e-4
    gains: dict = field(default_factory=lambda: dict(DEFAULT_GAINS))
    adaptation: dict = field(default_factory=lambda: dict(Gamma=0.1, Gamma1=1e-7, Gamma2=1.0))
    frozen: bool = False
    payload_mass: float = 0.0

    def replace(self, **overrides) -> "FakePreset":
        out = self
        for key, val in overrides.items():
            key = key.replace("__", ".")
            section, _, name = key.rpartition(".")
            if section == "gains":
                out = dataclasses.replace(out, gains={**out.gains, name: float(val)})
            elif section == "adaptation" and name != "frozen":
                out = dataclasses.replace(out, adaptation={**out.adaptation, name: float(val)})
            elif name == "frozen":
                out = dataclasses.replace(out, frozen=bool(val))
            elif name == "payload_mass":
                out = dataclasses.replace(out, payload_mass=float(val))
            else:
                raise KeyError(key)
        return out


# The fake hands out the real snapshot and condition types, so it cannot drift from them.
FakeSnapshot = Snapshot
FakeCondition = Condition


class FakeSimulation:
    def __init__(self, preset: FakePreset | None = None, *, unstable_kn1: float = 1e3,
                 log_every: int = 2):
        self.preset = preset or FakePreset()
        self.n, self.m, self.dt = self.preset.n, self.preset.m, float(self.preset.dt)
        self.unstable_kn1 = unstable_kn1
        self.log_every = log_every
        pr = self.preset
        if isinstance(pr, FakePreset):
            self._gains = dict(pr.gains)
            self._adapt = dict(pr.adaptation)
            self.frozen = pr.frozen
        else:  # a real tendonlab.presets.Preset (dataclasses)
            self._gains = {k: float(getattr(pr.gains, k)) for k in GAIN_NAMES}
            self._adapt = {k: float(getattr(pr.adaptation, k)) for k in ("Gamma", "Gamma1", "Gamma2")}
            self.frozen = bool(pr.adaptation.frozen)
        self.in_advance = False
        self.violations: list[str] = []  # set_* calls made during advance()
        self.gain_log: list[tuple[int, str, float]] = []  # (step count, name, value)
        self.block_boundaries: list[int] = [0]  # cumulative steps after each advance()
        self.reset_count = 0
        self.reset()

    # --- state
    def reset(self) -> None:
        self.steps = 0
        self.t = 0.0
        self.e = np.array([0.05 * (-1) ** j for j in range(self.n)])
        self.v = np.zeros(self.n)
        self.phi_hat = np.full(4, 1.3)
        self.diverged = False
        self._log: list[FakeSnapshot] = []
        self.reset_count += 1
        self.block_boundaries = [0]
        self._log.append(self.snapshot())

    @property
    def gains(self) -> dict:
        return dict(self._gains)

    @property
    def adaptation(self) -> dict:
        return dict(self._adapt)

    def set_gain(self, name: str, value: float) -> None:
        if name not in GAIN_NAMES:
            raise KeyError(f"unknown gain {name!r}")
        if self.in_advance:
            self.violations.append(f"set_gain({name}) during advance at step {self.steps}")
        self._gains[name] = float(value)
        self.gain_log.append((self.steps, name, float(value)))

    def set_adaptation(self, name: str, value: float) -> None:
        if name not in self._adapt:
            raise KeyError(name)
        if self.in_advance:
            self.violations.append(f"set_adaptation({name}) during advance")
        self._adapt[name] = float(value)

    def set_frozen(self, frozen: bool) -> None:
        self.frozen = bool(frozen)

    # --- dynamics
    def _q_d(self, t: float) -> np.ndarray:
        return 0.5 * np.sin(np.arange(1, self.n + 1) * t)

    def advance(self, n_steps: int) -> int:
        if self.diverged:
            raise DivergenceError(self.t, "advance() after divergence: reset first")
        self.in_advance = True
        try:
            g = self._gains
            for _ in range(int(n_steps)):
                stiff = g["alpha1"] * g["k"]
                if g["kn1"] > self.unstable_kn1:
                    stiff = -50.0
                a = -stiff * self.e - g["alpha2"] * self.v
                v = self.v + self.dt * a
                e = self.e + self.dt * v
                if not np.all(np.isfinite(e)) or np.max(np.abs(e)) > 1e3:
                    self.diverged = True
                    raise DivergenceError(self.t, "|e| exceeded 1e3 rad")
                self.v, self.e = v, e
                if not self.frozen:
                    self.phi_hat += self.dt * self._adapt["Gamma"] * (1.0 - self.phi_hat)
                self.steps += 1
                self.t = self.steps * self.dt
                if self.steps % self.log_every == 0:
                    self._log.append(self.snapshot())
        finally:
            self.in_advance = False
            self.block_boundaries.append(self.steps)
        return int(n_steps)

    def snapshot(self) -> FakeSnapshot:
        n, m = self.n, self.m
        q_d = self._q_d(self.t)
        q = q_d - self.e
        tension = 20.0 + 100.0 * np.resize(self.e, m)
        return FakeSnapshot(
            t=self.t, q=q.copy(), q_d=q_d, e=self.e.copy(), theta=np.resize(q, m) * 2.0,
            tension=tension, tau_a=0.01 * tension, eta_f=np.resize(self.v, m) * 0.1,
            eta_L=np.resize(self.e, m) * 0.2, phi_r_hat=np.repeat(self.phi_hat[:2], 11 * n // 2 + 1)[: 11 * n],
            phi_r=np.ones(11 * n), phi_1_hat=np.resize(self.phi_hat, 2 * m), phi_1=np.ones(2 * m),
            phi_2_hat=np.resize(self.phi_hat, 2 * m), phi_2=np.ones(2 * m),
            K_f=1.0, K_L=1.0, V=float(self.e @ self.e + self.v @ self.v),
        )

    def drain_samples(self) -> dict[str, np.ndarray]:
        log, self._log = self._log, []
        if not log:
            return {}
        out = {}
        for f in dataclasses.fields(FakeSnapshot):
            out[f.name] = np.array([getattr(s, f.name) for s in log], dtype=float)
        return out

    # --- diagnostics
    def gain_conditions(self) -> list[FakeCondition]:
        g = self._gains
        return [
            FakeCondition("kn1 bound", "kn1 <= 1e3", g["kn1"] <= self.unstable_kn1, ""),
            FakeCondition("Jbar", "Jbar >= J", None, "J is unknown"),
        ]

    def current_preset(self):
        if not isinstance(self.preset, FakePreset):
            ov = {f"gains.{k}": v for k, v in self._gains.items()}
            ov.update({f"adaptation.{k}": v for k, v in self._adapt.items()})
            ov["adaptation.frozen"] = self.frozen
            return self.preset.replace(**ov)
        return dataclasses.replace(self.preset, gains=dict(self._gains),
                                   adaptation=dict(self._adapt), frozen=self.frozen)

    def history(self):
        return None
