"""``simulate(preset, duration)``: one headless closed-loop run."""
from __future__ import annotations

import time

from ..errors import DivergenceError
from .result import SimResult
from .simulation import LOG_DT, Simulation


def simulate(preset, duration: float | None = None, *, log_dt: float = LOG_DT, progress=None,
             filter_offset: bool = False, raise_on_divergence: bool = True, block_time: float = 0.05,
             **overrides) -> SimResult:
    """Run the closed loop of ``preset`` for ``duration`` seconds (default: the preset's).

    ``preset`` is a Preset or a path/name for :func:`tendonlab.load_preset` (``overrides``
    go to it). ``progress(t, duration)`` is called after every block. On divergence a
    :class:`DivergenceError` is raised with the data up to the last good step in its
    ``.result`` (or, with ``raise_on_divergence=False``, that result is returned with
    ``status`` set to the message).
    """
    from ..presets import Preset, load_preset
    if not isinstance(preset, Preset):
        preset = load_preset(preset, **overrides)
    elif overrides:
        preset = preset.replace(**overrides)
    duration = float(preset.duration if duration is None else duration)
    sim = Simulation(preset, log_dt=log_dt, filter_offset=filter_offset)
    total = int(round(duration / sim.dt))
    block = max(1, int(round(block_time / sim.dt)))
    t0 = time.perf_counter()
    try:
        while sim.step < total:
            sim.advance(min(block, total - sim.step))
            if progress is not None:
                progress(sim.t, duration)
    except DivergenceError as err:
        res = sim.history()
        res.status = str(err)
        res.wall_time = time.perf_counter() - t0
        if raise_on_divergence:
            err.result = res
            raise
        return res
    wall = time.perf_counter() - t0
    # log the final state too
    sim.finish()
    res = sim.history()
    res.wall_time = wall
    return res
