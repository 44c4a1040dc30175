"""``tendonlab bench``: how fast the compiled closed loop and the plant alone run.

For each preset, in one process: the full closed loop (:meth:`Simulation.advance`, with
its usual 1 ms logging) and the plant alone (:func:`~tendonlab.sim.integrator.rk4_block_open`
with a constant τ_a = R_a·f_t(0), the torque that balances the initial tensions, each
block of 0.05 s restarting from x(0)), both with the preset's dt, each for about ``seconds`` of wall time after a warm-up that
triggers (or loads from cache) the numba compilation. Reports rates and ratios only;
there is no pass/fail.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .errors import DivergenceError
from .sim import integrator as I
from .sim.simulation import Simulation

#: columns of :func:`run_bench` rows, with their headings
COLUMNS = (("preset", "preset"), ("dt", "dt [s]"),
           ("closed_steps_per_s", "closed loop steps/s"), ("closed_rtf", "closed loop × real time"),
           ("plant_steps_per_s", "plant only steps/s"), ("plant_rtf", "plant only × real time"),
           ("cost_ratio", "cost closed / plant"))


def _closed_loop(sim: Simulation, seconds: float, block: int) -> tuple[int, float, int]:
    """(steps, wall, restarts): advance in blocks until ``seconds`` of wall time passed."""
    steps, restarts = 0, 0
    t0 = time.perf_counter()
    wall = 0.0
    while wall < seconds:
        try:
            steps += sim.advance(block)
        except DivergenceError:
            restarts += 1
            steps += 1           # the partial block still cost time; count conservatively
            sim.reset()
        wall = time.perf_counter() - t0
    return steps, wall, restarts


def _plant_setup(sim: Simulation):
    n, m = sim.n, sim.m
    npl = 2 * n + 2 * m
    x0 = np.ascontiguousarray(sim.xp[:npl].copy())
    f0 = sim.tensions(sim.x[None, :])[0]
    tau = np.ascontiguousarray((sim.R_a * f0)[None, :])
    z = np.zeros
    scratch = (z(n), z(m), z(m), z(n), z(n), z(n))
    kp, xps = z((5, npl)), z(npl)
    log_x, log_tau = z((4, npl)), z((4, m))
    return x0, tau, scratch, kp, xps, log_x, log_tau


def _plant_block(sim, xp, nsteps, tau, rows, scratch, kp, xps, log_x, log_tau):
    ch = sim.chain
    # log_every larger than the block: at most one row is logged (at s = 0)
    return I.rk4_block_open(xp, nsteps, sim.dt, tau, rows, sim.n, sim.m,
                            sim.J_j, sim.R_a, sim.J, sim.B, sim.law, sim.k1, sim.k3, sim.pull_only,
                            ch.rot, ch.trans, ch.axis, ch.mass, ch.com, ch.inertia, ch.gravity,
                            ch.damping, ch.work_vec, ch.work_mat, *scratch, kp, xps,
                            nsteps + 1, 0, log_x, log_tau)


def _plant_only(sim: Simulation, seconds: float, block: int) -> tuple[int, float, int]:
    x0, tau, scratch, kp, xps, log_x, log_tau = _plant_setup(sim)
    rows = np.zeros(block, dtype=np.int64)
    xp = x0.copy()
    _plant_block(sim, xp, 2, tau, rows, scratch, kp, xps, log_x, log_tau)      # warm-up / compile
    xp[:] = x0
    steps, restarts = 0, 0
    t0 = time.perf_counter()
    wall = 0.0
    while wall < seconds:
        # every block starts again from x(0): the constant torque does not hold the arm, and
        # over many simulated seconds it would wander off (the cost per step does not depend on it)
        xp[:] = x0
        done, status, _ = _plant_block(sim, xp, block, tau, rows, scratch, kp, xps, log_x, log_tau)
        steps += done
        if status != I.OK:
            restarts += 1
        wall = time.perf_counter() - t0
    return steps, wall, restarts


def bench_preset(preset, seconds: float = 2.0, block_time: float = 0.05) -> dict:
    """Measure one preset (a Preset, or a name/path); returns one row of :func:`run_bench`."""
    from .presets import Preset, load_preset
    if not isinstance(preset, Preset):
        preset = load_preset(preset)
    t_build = time.perf_counter()
    sim = Simulation(preset, max_log_rows=50_000)    # bounded log, as in the dashboard
    block = max(1, int(round(block_time / sim.dt)))
    try:                                   # warm-up: compile (or load) the numba kernels
        sim.advance(min(block, 20))
    except DivergenceError:
        pass
    sim.reset()
    build = time.perf_counter() - t_build
    c_steps, c_wall, c_restarts = _closed_loop(sim, seconds, block)
    sim.reset()
    p_steps, p_wall, p_restarts = _plant_only(sim, seconds, block)
    c_rate = c_steps / c_wall if c_wall > 0 else math.nan
    p_rate = p_steps / p_wall if p_wall > 0 else math.nan
    return dict(preset=preset.file.stem, name=preset.name, dt=sim.dt, n=sim.n, m=sim.m, p=sim.p,
                closed_steps=c_steps, closed_wall=c_wall, closed_steps_per_s=c_rate,
                closed_rtf=c_rate * sim.dt, closed_restarts=c_restarts,
                plant_steps=p_steps, plant_wall=p_wall, plant_steps_per_s=p_rate,
                plant_rtf=p_rate * sim.dt, plant_restarts=p_restarts,
                cost_ratio=p_rate / c_rate if c_rate > 0 else math.nan, setup_wall=build)


def run_bench(presets=None, seconds: float = 2.0, progress=None) -> list[dict]:
    """Benchmark each preset (default: every shipped preset); one dict per preset.

    Keys: preset, name, dt, n, m, p, closed_steps, closed_wall, closed_steps_per_s,
    closed_rtf (simulated seconds per wall second), closed_restarts (divergences that
    forced a reset), plant_* likewise, cost_ratio (closed-loop cost per step over the
    plant's), setup_wall (model build + warm-up). ``progress(i, total, name)`` is called
    before each preset.
    """
    from .presets import list_presets
    presets = list(presets) if presets else [p.stem for p in list_presets()]
    rows = []
    for i, p in enumerate(presets):
        if progress is not None:
            progress(i, len(presets), p.file.stem if hasattr(p, "file") else str(p))
        rows.append(bench_preset(p, seconds))
    return rows
