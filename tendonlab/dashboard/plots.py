"""Live uPlot charts with a rolling time window.

Each push resends the whole (bounded, decimated) window -- uPlot has no append -- with a
fixed x range moved with the window (an automatic x scale sometimes drew no lines while
streaming; see /work/shared/design/browser-testing.md) and a calm, sticky y range
computed here. Small quantities are shown with an SI prefix (mrad, mN, ...) because
uPlot prints tick labels with at most three decimals.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import viser
import viser.uplot as uplot

from .colors import series_color
from .timing import si_factor, sticky_range

SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def sub(i: int) -> str:
    return str(i).translate(SUB)


Make = Callable[[dict, object], list]


@dataclass
class _Axis:
    make: Make  # (samples, snapshot) -> list of y arrays (base units)
    include: tuple[float, ...]
    scaled: bool  # apply an SI prefix to the unit
    yrange: tuple[float, float] | None = None
    factor: float = 1.0
    prefix: str = ""


@dataclass
class _Chart:
    handle: viser.GuiUplotHandle
    title: str  # format string with {p} (left axis prefix) and {p2} (right axis prefix)
    left: _Axis
    right: _Axis | None = None
    shown_title: str = ""


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    d = float(np.linalg.norm(den))
    if d == 0:
        return np.full(num.shape[0], np.nan)
    return np.linalg.norm(num, axis=1) / d


class PlotPanel:
    """The live plots (one column of charts).

    Args:
        server: viser server (charts are shared by every tab).
        joint_names, m: labels and number of tendons.
        window_s: rolling window [s] of simulated time.
        max_points: points per series per push (decimated).
        container: GUI container to put the charts in (e.g. a panel tab).
    """

    def __init__(self, server: viser.ViserServer, joint_names: tuple[str, ...], m: int, *,
                 window_s: float = 10.0, max_points: int = 500, height: int = 130, container=None):
        self.server = server
        self.window_s = float(window_s)
        self.max_points = int(max_points)
        self.n, self.m = len(joint_names), int(m)
        self.generation = None
        self.pushes = 0
        self.charts: list[_Chart] = []
        n, m = self.n, self.m
        ctx = container if container is not None else server.gui.add_folder("Plots")
        with ctx:
            self._add("Tracking error e = q_d − q  [{p}rad]",
                      [f"e{sub(j + 1)} {joint_names[j]}" for j in range(n)],
                      _Axis(lambda s, snap: [s["e"][:, j] for j in range(n)], (0.0,), True), height=height)
            self._add("Tension error η_f = f_t − f_d  [{p}N]",
                      [f"η_f{sub(i + 1)}" for i in range(m)],
                      _Axis(lambda s, snap: [s["eta_f"][:, i] for i in range(m)], (0.0,), True), height=height)
            self._add("Actuator-level error η_L  (39)  [{p}N m s]",
                      [f"η_L{sub(i + 1)}" for i in range(m)],
                      _Axis(lambda s, snap: [s["eta_L"][:, i] for i in range(m)], (0.0,), True), height=height)
            self._add("Parameter estimate / true value  (dashed 1 = exact)",
                      ["‖φ̂_r‖/‖φ_r‖ link", "‖φ̂₁‖/‖φ₁‖ actuator", "‖φ̂₂‖/‖φ₂‖ actuator", "Ĵ₁/J₁", "exact"],
                      _Axis(self._ratios, (1.0,), False), height=height,
                      styles={4: dict(stroke="#777777", dash=(6.0, 4.0), width=1.5)})
            self._add("Tension f_t [{p}N] (solid) · motor torque τ_a [{p2}N m] (dashed, right)",
                      [f"f_t{sub(i + 1)}" for i in range(m)] + [f"τ_a{sub(i + 1)}" for i in range(m)],
                      _Axis(lambda s, snap: [s["tension"][:, i] for i in range(m)], (0.0,), True),
                      right=_Axis(lambda s, snap: [s["tau_a"][:, i] for i in range(m)], (0.0,), True),
                      height=height + 20, x_label=True)

    # ------------------------------------------------------------------ build
    def _add(self, title: str, labels: list[str], left: _Axis, *, right: _Axis | None = None,
             height: int = 130, styles: dict | None = None, x_label: bool = False) -> None:
        styles = styles or {}
        k = len(labels)
        n_left = k if right is None else k // 2
        series = [uplot.Series(label="t [s]")]
        for i, lab in enumerate(labels):
            ci = i if i < n_left else i - n_left
            s = uplot.Series(label=lab, stroke=series_color(ci), width=2.0,
                             scale="y" if i < n_left else "y2")
            if i >= n_left:
                s.update(dash=(5.0, 4.0), width=1.5)
            s.update(styles.get(i, {}))
            series.append(s)
        font = "13px sans-serif"
        xa = uplot.Axis(size=28 if not x_label else 44, font=font)
        if x_label:
            xa.update(label="simulated time t [s]", labelSize=16, labelFont="bold 13px sans-serif")
        axes = [xa, uplot.Axis(scale="y", size=52, font=font)]
        scales = {"x": uplot.Scale(time=False, range=(0.0, self.window_s)), "y": uplot.Scale(range=(-1.0, 1.0))}
        if right is not None:
            axes.append(uplot.Axis(scale="y2", side=1, size=52, font=font, grid=uplot.Axis_Grid(show=False)))
            scales["y2"] = uplot.Scale(range=(-1.0, 1.0))
        data = tuple(np.zeros(2) for _ in range(k + 1))
        data[0][1] = 1e-3
        shown = title.format(p="", p2="")
        handle = self.server.gui.add_uplot(
            data=data, series=tuple(series), title=shown, scales=scales, axes=tuple(axes),
            legend=uplot.Legend(show=True, live=False), cursor=uplot.Cursor(show=False),
            height=height, aspect=2.0, padding=(4, 8 if right is not None else 20, 0, 0))
        self.charts.append(_Chart(handle, title, left, right, shown))

    def _ratios(self, s, snap) -> list[np.ndarray]:
        k = len(s["t"])
        out = [_ratio(s["phi_r_hat"], snap.phi_r), _ratio(s["phi_1_hat"], snap.phi_1),
               _ratio(s["phi_2_hat"], snap.phi_2)]
        j1 = float(snap.phi_1[0]) if len(snap.phi_1) else 0.0
        out.append(s["phi_1_hat"][:, 0] / j1 if j1 else np.full(k, np.nan))
        out.append(np.ones(k))
        return out

    # ----------------------------------------------------------------- update
    def update(self, samples: dict, snapshot, generation: int) -> bool:
        """Push the window (samples from ``runner.samples(...)``). Returns True if pushed."""
        if generation != self.generation:
            self.generation = generation
            for c in self.charts:
                for ax in (c.left, c.right):
                    if ax is not None:
                        ax.yrange = None
        if not samples or len(samples.get("t", ())) < 2:
            return False
        t = np.asarray(samples["t"], dtype=float)
        t1 = float(t[-1])
        xr = (0.0, max(t1, self.window_s)) if t1 < self.window_s else (t1 - self.window_s, t1)
        with self.server.atomic():
            for c in self.charts:
                ys = self._axis_data(c.left, samples, snapshot)
                scales = {"x": uplot.Scale(time=False, range=xr), "y": uplot.Scale(range=self._shown(c.left))}
                if c.right is not None:
                    ys = ys + self._axis_data(c.right, samples, snapshot)
                    scales["y2"] = uplot.Scale(range=self._shown(c.right))
                title = c.title.format(p=c.left.prefix, p2=c.right.prefix if c.right else "")
                if title != c.shown_title:
                    c.handle.title = title
                    c.shown_title = title
                c.handle.data = (t, *ys)
                c.handle.scales = scales
        self.pushes += 1
        return True

    @staticmethod
    def _shown(ax: _Axis) -> tuple[float, float]:
        lo, hi = ax.yrange
        return (lo * ax.factor, hi * ax.factor)

    @staticmethod
    def _axis_data(ax: _Axis, samples, snapshot) -> list[np.ndarray]:
        ys = [np.asarray(y, dtype=float) for y in ax.make(samples, snapshot)]
        finite = [y[np.isfinite(y)] for y in ys]
        vals = np.concatenate(finite) if finite else np.zeros(0)
        if vals.size:
            r = sticky_range(float(vals.min()), float(vals.max()), ax.yrange, include=ax.include)
            ax.yrange = (float(r[0]), float(r[1]))
        elif ax.yrange is None:
            ax.yrange = (-1.0, 1.0)
        if ax.scaled:
            ax.factor, ax.prefix = si_factor(max(abs(ax.yrange[0]), abs(ax.yrange[1])))
        return [y * ax.factor for y in ys] if ax.factor != 1.0 else ys

    def remove(self) -> None:
        for c in self.charts:
            c.handle.remove()
        self.charts = []
