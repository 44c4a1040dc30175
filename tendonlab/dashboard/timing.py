"""Small pure helpers for rate limiting and plot ranges (no viser, no threads)."""
from __future__ import annotations

import math


def due(now: float, last: float | None, rate_hz: float) -> bool:
    """True when a push is due: nothing pushed yet, or at least ``1/rate_hz`` s since ``last``.

    The scene is pushed at <= 30 Hz and the plots at 10-20 Hz whatever the simulation
    rate (mjlab's viewer does the same).
    """
    if last is None:
        return True
    return (now - last) >= 1.0 / rate_hz


class RateLimiter:
    """``ready(now)`` is :func:`due` plus remembering the last accepted time."""

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.last: float | None = None

    def ready(self, now: float) -> bool:
        if due(now, self.last, self.rate_hz):
            # Keep a steady cadence without drifting, but never bank more than a period.
            period = 1.0 / self.rate_hz
            self.last = now if self.last is None or now - self.last > 2 * period else self.last + period
            return True
        return False


def nice_step(span: float) -> float:
    """1, 2 or 5 times a power of ten, about span/4."""
    if not (span > 0 and math.isfinite(span)):
        return 1.0
    raw = span / 4.0
    mag = 10.0 ** math.floor(math.log10(raw))
    for f in (1.0, 2.0, 5.0, 10.0):
        if raw <= f * mag:
            return f * mag
    return 10.0 * mag


def sticky_range(lo: float, hi: float, prev: tuple[float, float] | None, *,
                 include: tuple[float, ...] = (), min_span: float = 1e-9,
                 shrink: float = 0.5) -> tuple[float, float]:
    """A calm y range for a live plot: grows at once to contain the data, shrinks only
    when the data uses less than ``shrink`` of it; bounds are rounded to nice steps.

    ``include`` values (e.g. 0, or 1 for a ratio plot) are always inside.
    """
    vals = [v for v in (lo, hi, *include) if math.isfinite(v)]
    if not vals:
        return prev if prev is not None else (-1.0, 1.0)
    lo, hi = min(vals), max(vals)
    span = max(hi - lo, min_span, 1e-6 * max(abs(lo), abs(hi)))
    if prev is not None:
        p_lo, p_hi = prev
        contains = p_lo <= lo and hi <= p_hi
        if contains and (hi - lo) >= shrink * (p_hi - p_lo):
            return prev
    pad = 0.08 * span
    step = nice_step(span + 2 * pad)
    out_lo = math.floor((lo - pad) / step) * step
    out_hi = math.ceil((hi + pad) / step) * step
    for v in include:  # don't pad across an included value (e.g. 0 for tensions >= 0)
        if lo >= v > out_lo:
            out_lo = v
        if hi <= v < out_hi:
            out_hi = v
    return (out_lo, out_hi)


def si_factor(maxabs: float, floor: float = 0.1) -> tuple[float, str]:
    """(factor, SI prefix) for a plot axis: the smallest of 1, 1e3, 1e6, 1e9 that lifts
    ``maxabs`` to at least ``floor`` (uPlot prints tick labels with at most 3 decimals,
    so ±0.0004 would read "0")."""
    if not (maxabs > 0 and math.isfinite(maxabs)):
        return 1.0, ""
    for factor, prefix in ((1.0, ""), (1e3, "m"), (1e6, "µ"), (1e9, "n")):
        if maxabs * factor >= floor:
            return factor, prefix
    return 1e9, "n"
