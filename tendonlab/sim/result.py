"""Named result of a run: arrays by name, saved as NPZ or CSV."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__

# NPZ keys documented in the README (shape in brackets; k = number of logged samples)
NPZ_DOC = {
    "t": "time [s] (k,)",
    "q": "link positions [rad] (k, n)",
    "q_d": "desired link positions [rad] (k, n)",
    "e": "tracking error q_d − q [rad] (k, n)",
    "e_f": "filter state e_f of (6), from the w-filter (19) [rad] (k, n)",
    "theta": "actuator positions [rad] (k, m)",
    "tension": "tendon tensions f_t(l) [N] (k, m)",
    "tau_a": "actuator torques τ_a (48) [N m] (k, m)",
    "f_d": "desired tensions f_d (13) [N] (k, m)",
    "u_L": "virtual input u_L (41) (k, m)",
    "eta_f": "η_f = f_t − f_d (11) [N] (k, m)",
    "eta_L": "η_L = v02 − u_L (39) (k, m)",
    "K_f": "nonlinear damping gain K_f (43) (k,)",
    "K_L": "nonlinear damping gain K_L (49) (k,)",
    "phi_r_hat": "link-parameter estimate φ̂_r (21), non-zero regressor columns (k, p)",
    "phi_1_hat": "estimate of φ1 = [J; B] (44) (k, 2m)",
    "phi_2_hat": "estimate of φ2 = [1/J; B/J] (50) (k, 2m)",
    "phi_r": "true φ_r (p,)", "phi_1": "true φ1 (2m,)", "phi_2": "true φ2 (2m,)",
    "phi_r_columns": "indices of the kept columns of [Y, diag(q̇)] (p,)",
    "qdot": "true link velocities [rad/s] (diagnostic) (k, n)",
    "thetadot": "true actuator velocities [rad/s] (diagnostic) (k, m)",
    "thetadot_hat": "actuator-velocity estimate (31) with φ̂2 and without r̃2 (k, m)",
    "thetadot_31": "(31) with the true J, B and without r̃2 (= θ̇ − r̃2) (k, m)",
    "eta": "η (5) from the true ė (diagnostic) (k, n)",
    "r_tilde": "observer error r̃ (29) (diagnostic) (k, 2m)",
    "V": "Lyapunov function (71) (k,)", "V1": "(59) (k,)", "V2": "(65) (k,)", "V3": "(69) (k,)",
    "phi_r_err": "φ_r − φ̂_r (k, p)", "phi_1_err": "φ1 − φ̂1 (k, 2m)", "phi_2_err": "φ2 − φ̂2 (k, 2m)",
    "e_f6": "e_f from (6) integrated with the true ė (diagnostic) (k, n)",
    "phi_r14": "φ̂_r from (14) integrated with the true η (diagnostic) (k, p)",
    "preset_toml": "the preset's TOML text", "version": "tendonlab version",
    "status": "'ok' or the divergence message",
}


@dataclass
class SimResult:
    """Arrays of a run by name (see :data:`NPZ_DOC`), plus the preset and status."""

    arrays: dict
    preset_toml: str
    status: str = "ok"
    wall_time: float = float("nan")
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_simulation(cls, sim, samples: dict, status: str = "ok", wall_time: float = float("nan")):
        arrays = dict(samples)
        arrays["phi_r"] = sim.phi_r
        arrays["phi_1"] = sim.phi_1
        arrays["phi_2"] = sim.phi_2
        arrays["phi_r_columns"] = sim.cols
        try:
            toml = sim.current_preset().to_toml()
        except Exception:          # pragma: no cover - keep the data even if export fails
            toml = sim.preset.source
        meta = dict(n=sim.n, m=sim.m, p=sim.p, dt=sim.dt, preset=sim.preset.name)
        return cls(arrays=arrays, preset_toml=toml, status=status, wall_time=wall_time, meta=meta)

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    def __getitem__(self, name):
        return self.arrays[name]

    def keys(self):
        return self.arrays.keys()

    @property
    def duration(self) -> float:
        t = self.arrays["t"]
        return float(t[-1]) if len(t) else 0.0

    def save(self, path) -> Path:
        """Write an NPZ with every array, the preset TOML text and the package version."""
        path = Path(path)
        np.savez_compressed(path, **self.arrays, preset_toml=np.array(self.preset_toml),
                            version=np.array(__version__), status=np.array(self.status))
        return path

    def to_csv(self, path) -> Path:
        """Write the time series as CSV, one column per component (t, q_1, ..., tau_a_1, ...)."""
        path = Path(path)
        t = self.arrays["t"]
        k = len(t)
        cols, names = [], []
        for key, a in self.arrays.items():
            a = np.asarray(a)
            if a.ndim == 0 or a.shape[0] != k or key == "t":
                continue
            if a.ndim == 1:
                cols.append(a[:, None])
                names.append(key)
            else:
                a2 = a.reshape(k, -1)
                cols.append(a2)
                names.extend(f"{key}_{i + 1}" for i in range(a2.shape[1]))
        data = np.hstack([t[:, None]] + cols) if cols else t[:, None]
        np.savetxt(path, data, delimiter=",", header=",".join(["t"] + names), comments="", fmt="%.10g")
        return path
