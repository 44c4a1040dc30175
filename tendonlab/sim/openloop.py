"""Open-loop replay: drive the plant (1)-(3) with recorded actuator torques, no controller.

``tendonlab run PRESET --torque-csv FILE`` calls :func:`replay`. The plant, its parameters
and its initial state are exactly those of :class:`~tendonlab.sim.simulation.Simulation`
(same q(0), θ(0) -- so the tensions start at the preset's pretensioned f_d(0) -- and the
preset's q̇(0), θ̇(0)); only the controller is replaced by a table of torques.

CSV format
----------
A header row, then one row per sample::

    t,tau_1,tau_2,tau_3
    0.0,0.21,0.19,0.20
    0.5,0.25,0.19,0.20

* exactly 1 + m columns (m = number of actuators of the preset): t [s], then τ_a [N m];
* t strictly increasing, every value a finite number;
* the first row's t must be ≤ 0: the replay starts at t = 0 and the input must be defined
  from there (an error, not a silent zero torque -- a zero torque would release the
  pretensioned tendons and is almost never what a recording meant).

Zero-order hold: row i's torques act from its t_i until the next row's t_{i+1}; after the
last row they hold until the end. The RK4 step s covers [s·dt, (s+1)·dt) and uses the row
active at s·dt, so a change at a time between two grid points takes effect at the next
grid point (within a tolerance of 1e-6·dt, to absorb rounding in the CSV's time column).
The whole step -- all four RK4 stages -- uses that one torque.
"""
from __future__ import annotations

import csv
import math
import time
from pathlib import Path

import numpy as np

from ..errors import DivergenceError, PresetError
from . import integrator as I
from .result import SimResult
from .simulation import LOG_DT, Simulation

#: keys of the NPZ written by a replay (a subset of :data:`tendonlab.sim.result.NPZ_DOC`)
REPLAY_KEYS = ("t", "q", "qdot", "theta", "thetadot", "tension", "tau_a")

_TIME_TOL = 1e-6   # [dt] tolerance when assigning rows to steps


def read_torque_csv(csv_path, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a torque table: returns (t (k,), tau (k, m)).

    Raises :class:`PresetError` naming the file, the row (1-based line number) and
    column, and the offending value.
    """
    path = Path(csv_path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise PresetError(path, "<file>", str(path), f"cannot read the torque CSV: {exc.strerror or exc}") from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(text.splitlines()))]
    rows = [(ln, [c.strip() for c in r]) for ln, r in rows if any(c.strip() for c in r)]
    if not rows:
        raise PresetError(path, "<file>", "", "the torque CSV is empty (expected a header row t,tau_1..tau_m)")
    ncol = 1 + m
    expected = "t," + ",".join(f"tau_{i + 1}" for i in range(m))
    hl, header = rows[0]
    if _all_numbers(header):
        raise PresetError(path, f"row {hl}", ",".join(header),
                          f"a header row is required (e.g. {expected}); the first row looks like data")
    if len(header) != ncol:
        raise PresetError(path, f"row {hl} (header)", ",".join(header),
                          f"expected {ncol} columns (t and one torque per actuator, m = {m}): {expected}")
    if header[0].lower() != "t":
        raise PresetError(path, f"row {hl}, column 1 (header)", header[0],
                          f"the first column must be the time t [s] (expected header {expected})")
    if len(rows) < 2:
        raise PresetError(path, "<file>", ",".join(header), "the torque CSV has a header but no data rows")
    data = np.empty((len(rows) - 1, ncol))
    for k, (ln, r) in enumerate(rows[1:]):
        if len(r) != ncol:
            raise PresetError(path, f"row {ln}", ",".join(r),
                              f"expected {ncol} columns ({', '.join(header)}), got {len(r)}")
        for c, cell in enumerate(r):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
                ok = False
            else:
                ok = math.isfinite(v)
            if not ok:
                raise PresetError(path, f"row {ln}, column {c + 1} ({header[c]})", cell,
                                  "not a finite number")
            data[k, c] = v
        if k > 0 and not data[k, 0] > data[k - 1, 0]:
            raise PresetError(path, f"row {ln}, column 1 ({header[0]})", r[0],
                              f"t must be strictly increasing (previous row: t = {rows[k][1][0]})")
    if data[0, 0] > 0.0:
        raise PresetError(path, f"row {rows[1][0]}, column 1 ({header[0]})", rows[1][1][0],
                          "the first row's t must be <= 0: the replay starts at t = 0 and the torque "
                          "must be defined from there (no implicit zero torque)")
    return data[:, 0].copy(), np.ascontiguousarray(data[:, 1:])


def _all_numbers(cells) -> bool:
    try:
        [float(c) for c in cells]
    except ValueError:
        return False
    return True


def rows_of_steps(t_rows: np.ndarray, nsteps: int, dt: float) -> np.ndarray:
    """Index of the row active (zero-order hold) at the start of each step s·dt."""
    ts = np.arange(nsteps) * dt + _TIME_TOL * dt
    idx = np.searchsorted(t_rows, ts, side="right") - 1
    return np.ascontiguousarray(np.maximum(idx, 0), dtype=np.int64)


def replay_torques(preset, t_rows, tau_rows, duration: float | None = None, *, log_dt: float = LOG_DT,
                   progress=None, raise_on_divergence: bool = True, block_time: float = 0.05,
                   sim: Simulation | None = None, source: str | None = None) -> SimResult:
    """Replay a torque table (t_rows (k,), tau_rows (k, m)) open loop; see :func:`replay`.

    ``sim``: an existing Simulation of the same preset to take the plant from (it is reset).
    """
    from ..presets import Preset, load_preset
    if not isinstance(preset, Preset):
        preset = load_preset(preset)
    t_rows = np.ascontiguousarray(t_rows, dtype=float)
    tau_rows = np.ascontiguousarray(np.atleast_2d(tau_rows), dtype=float)
    file = source or "<torques>"
    if sim is None:
        sim = Simulation(preset)
    else:
        sim.reset()
    n, m, dt = sim.n, sim.m, sim.dt
    if tau_rows.shape != (len(t_rows), m):
        raise PresetError(file, "tau", f"shape {tau_rows.shape}",
                          f"expected ({len(t_rows)}, {m}): one torque per actuator per row")
    if duration is None:
        duration = float(t_rows[-1])
        if not duration > 0:
            raise PresetError(file, "t", t_rows[-1], "the last row's t is not > 0, so the default "
                              "duration (= last t) is empty; give a duration")
    duration = float(duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise PresetError(file, "duration", duration, "must be a positive finite number [s]")
    total = int(round(duration / dt))
    row_of_step = rows_of_steps(t_rows, total, dt)

    ch = sim.chain
    npl = 2 * n + 2 * m
    xp = np.ascontiguousarray(sim.xp[:npl].copy())
    z = np.zeros
    scratch = (z(n), z(m), z(m), z(n), z(n), z(n))        # q, theta, f, v, tauj, qdd
    kp, xps = z((5, npl)), z(npl)
    log_every = max(1, int(round(log_dt / dt)))
    block = max(1, int(round(block_time / dt)))
    logs_x, logs_tau, logs_t = [], [], []
    step = 0
    status = I.OK
    t0 = time.perf_counter()
    while step < total:
        k = min(block, total - step)
        maxlog = k // log_every + 2
        log_x = np.empty((maxlog, npl))
        log_tau = np.empty((maxlog, m))
        done, status, nlog = I.rk4_block_open(
            xp, k, dt, tau_rows, row_of_step[step:step + k], n, m,
            sim.J_j, sim.R_a, sim.J, sim.B, sim.law, sim.k1, sim.k3, sim.pull_only,
            ch.rot, ch.trans, ch.axis, ch.mass, ch.com, ch.inertia, ch.gravity, ch.damping,
            ch.work_vec, ch.work_mat, *scratch, kp, xps, log_every, step % log_every, log_x, log_tau)
        if nlog:
            phase = step % log_every
            first = (log_every - phase) % log_every
            steps_logged = step + first + log_every * np.arange(nlog)
            logs_x.append(log_x[:nlog].copy())
            logs_tau.append(log_tau[:nlog].copy())
            logs_t.append(steps_logged * dt)
        step += done
        if progress is not None:
            progress(step * dt, duration)
        if status != I.OK:
            break
    wall = time.perf_counter() - t0
    # the final (last good) state, with the torque that would act next
    nxt = rows_of_steps(t_rows, step + 1, dt)[-1]
    if not logs_t or abs(logs_t[-1][-1] - step * dt) > 0.5 * dt:
        logs_x.append(xp[None, :].copy())
        logs_tau.append(tau_rows[nxt][None, :].copy())
        logs_t.append(np.array([step * dt]))
    X = np.concatenate(logs_x)
    T = np.concatenate(logs_t)
    arrays = dict(t=T, q=X[:, :n], qdot=X[:, n:2 * n], theta=X[:, 2 * n:2 * n + m],
                  thetadot=X[:, 2 * n + m:npl], tension=_tensions(sim, X), tau_a=np.concatenate(logs_tau))
    res = SimResult(arrays=arrays, preset_toml=preset.to_toml(), wall_time=wall,
                    meta=dict(n=n, m=m, dt=dt, preset=preset.name, mode="open-loop torque replay",
                              torque_source=str(file)))
    if status != I.OK:
        reason = ("a state became NaN or infinite" if status == I.NONFINITE else
                  "a state left any physically sensible range (|q| > 100 rad, a speed > 1e5 rad/s "
                  "or a tension > 1e7 N)")
        err = DivergenceError(step * dt, reason + " in the open-loop torque replay")
        res.status = str(err)
        if raise_on_divergence:
            err.result = res
            raise err
    return res


def _tensions(sim: Simulation, X: np.ndarray) -> np.ndarray:
    """f_t(l) of the plant rows X = [q | qdot | theta | thetadot] (k, 2n + 2m)."""
    n, m = sim.n, sim.m
    full = np.zeros((len(X), sim.layout.size))
    full[:, :2 * n + 2 * m] = X
    return sim.tensions(full)


def replay(preset, csv_path, duration: float | None = None, **kwargs) -> SimResult:
    """Replay the actuator torques of ``csv_path`` open loop on ``preset``'s plant.

    ``preset``: a Preset, or a name/path for :func:`tendonlab.load_preset`.
    ``duration`` [s]: default the last row's t. Returns a :class:`SimResult` with
    :data:`REPLAY_KEYS` (t, q, qdot, theta, thetadot, tension, tau_a; ``tau_a`` is the
    held torque of each logged step) and the preset TOML; ``.save(path)`` writes them
    with ``preset_toml`` and ``version``. Keyword arguments go to :func:`replay_torques`
    (``log_dt``, ``progress``, ``raise_on_divergence``). Raises :class:`PresetError` for
    a malformed CSV and :class:`DivergenceError` (with ``.result``) on divergence.
    """
    from ..presets import Preset, load_preset
    if not isinstance(preset, Preset):
        preset = load_preset(preset)
    t_rows, tau_rows = read_torque_csv(csv_path, len(preset.tendons))
    return replay_torques(preset, t_rows, tau_rows, duration, source=str(csv_path), **kwargs)
