"""PNG summary plot of a run (``tendonlab run ... --plot run.png``), matplotlib Agg only.

:func:`plot_result` draws a closed-loop :class:`~tendonlab.sim.result.SimResult`
(tracking error, η_f, η_L, parameter estimates over true values, tensions, τ_a) or an
open-loop torque replay (q, q̇, θ, tensions, τ_a).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

# pinocchio's Inertia.toDynamicParameters order, then one viscous friction per joint
_DYN_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")


def phi_r_label(column: int, n: int) -> str:
    """Name of column ``column`` of [Y, diag(q̇)] (11n columns): body parameter or F_d."""
    if column < 10 * n:
        return f"{_DYN_NAMES[column % 10]},{column // 10 + 1}"
    return f"F_d,{column - 10 * n + 1}"


def _get(result, key):
    try:
        return np.asarray(result[key])
    except (KeyError, TypeError):
        return None


def _title(result, title):
    if title:
        return title
    meta = getattr(result, "meta", None) or {}
    name = meta.get("preset")
    if name is None:
        toml = getattr(result, "preset_toml", "") or ""
        for line in str(toml).splitlines():
            if line.strip().startswith("name"):
                name = line.split("=", 1)[1].strip().strip('"')
                break
    name = name or "tendonlab run"
    mode = meta.get("mode")
    status = getattr(result, "status", "ok")
    s = f"{name}" + (f" — {mode}" if mode else "")
    if status and status != "ok":
        s += f"\n{status.split(';')[0]}"
    return s


def _lines(ax, t, y, label, unit, names=None, styles=None):
    y = np.asarray(y)
    if y.ndim == 1:
        y = y[:, None]
    for i in range(y.shape[1]):
        lab = names[i] if names is not None else f"{label}{_sub(i + 1)}"
        kw = dict(lw=1.0)
        if styles is not None:
            kw.update(styles[i])
        ax.plot(t, y[:, i], label=lab, **kw)
    ax.set_ylabel(f"{label} [{unit}]" if unit else label)
    ax.grid(True, alpha=0.3)
    if y.shape[1] <= 8:
        ax.legend(fontsize=7, loc="best", ncol=min(4, y.shape[1]))


def _sub(i: int) -> str:
    return str(i).translate(str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉"))


def _ratios(result):
    """(names, series (k, r)) of estimate/true for a few parameters and the norm ratios."""
    t = _get(result, "t")
    names, cols, styles = [], [], []
    pr_hat, pr = _get(result, "phi_r_hat"), _get(result, "phi_r")
    colidx = _get(result, "phi_r_columns")
    n = int((getattr(result, "meta", None) or {}).get("n", 0) or (_get(result, "q").shape[1]))
    if pr_hat is not None and pr is not None and pr.size:
        if colidx is None or len(colidx) != len(pr):
            colidx = np.arange(len(pr))
        # representative entries: the two largest true parameters (masses, first moments)
        for j in np.argsort(-np.abs(pr))[:2]:
            if abs(pr[j]) > 1e-12:
                names.append(f"φ̂_r/φ_r: {phi_r_label(int(colidx[j]), n)}")
                cols.append(pr_hat[:, j] / pr[j])
                styles.append(dict(ls="--"))
        names.append("‖φ̂_r‖/‖φ_r‖ (links)")
        cols.append(np.linalg.norm(pr_hat, axis=1) / np.linalg.norm(pr))
        styles.append(dict(lw=1.8))
    for key, lab, first in (("phi_1", "[J; B]", "J₁"), ("phi_2", "[1/J; B/J]", "1/J₁")):
        h, v = _get(result, key + "_hat"), _get(result, key)
        if h is not None and v is not None and np.linalg.norm(v) > 0:
            k = key[-1]
            if abs(v[0]) > 0:
                names.append(f"φ̂{k}/φ{k}: {first}")
                cols.append(h[:, 0] / v[0])
                styles.append(dict(ls=":"))
            names.append(f"‖φ̂{k}‖/‖φ{k}‖, φ{k} = {lab}")
            cols.append(np.linalg.norm(h, axis=1) / np.linalg.norm(v))
            styles.append(dict(lw=1.8))
    if not cols:
        return None
    return names, np.column_stack(cols) if len(t) else np.zeros((0, len(cols))), styles


def plot_result(result, path, title: str | None = None, dpi: int = 110) -> Path:
    """Write a PNG summary of ``result`` (a SimResult, or any mapping of arrays) to ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    t = _get(result, "t")
    closed = _get(result, "e") is not None
    fig = Figure(figsize=(13, 10), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 2, sharex=True).ravel()
    if closed:
        panels = [("e", "tracking error e = q_d − q", "rad", "e"),
                  ("eta_f", "tension error η_f = f_t − f_d", "N", "η_f"),
                  ("eta_L", "actuator-level error η_L = v₀₂ − u_L (39)", "N m s", "η_L"),
                  (None, "parameter estimates / true values", "", None),
                  ("tension", "tendon tensions f_t", "N", "f"),
                  ("tau_a", "actuator torques τ_a", "N m", "τ_a")]
    else:
        panels = [("q", "link positions q", "rad", "q"),
                  ("qdot", "link velocities q̇", "rad/s", "q̇"),
                  ("theta", "actuator positions θ", "rad", "θ"),
                  ("thetadot", "actuator velocities θ̇", "rad/s", "θ̇"),
                  ("tension", "tendon tensions f_t", "N", "f"),
                  ("tau_a", "actuator torques τ_a (held input)", "N m", "τ_a")]
    for ax, (key, head, unit, sym) in zip(axes, panels):
        ax.set_title(head, fontsize=10)
        if key is None:
            rr = _ratios(result)
            if rr is None or not len(t):
                ax.text(0.5, 0.5, "no parameter estimates", ha="center", transform=ax.transAxes)
                continue
            names, series, styles = rr
            _lines(ax, t, series, "estimate / true", "", names=names, styles=styles)
            ax.axhline(1.0, color="k", lw=0.6)
            ax.margins(y=0.6)                      # room for the legend
            ax.legend(fontsize=7, loc="best", ncol=2)
            continue
        y = _get(result, key)
        if y is None or not len(t):
            ax.text(0.5, 0.5, f"no {key}", ha="center", transform=ax.transAxes)
            continue
        if key == "tau_a" and not closed:
            for i in range(y.shape[1]):
                ax.step(t, y[:, i], where="post", lw=1.0, label=f"{sym}{_sub(i + 1)}")
            ax.set_ylabel(f"{sym} [{unit}]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, ncol=4)
        else:
            _lines(ax, t, y, sym, unit)
        if key == "tension":
            ax.axhline(0.0, color="k", lw=0.6)
    for ax in axes[-2:]:
        ax.set_xlabel("t [s]")
    fig.suptitle(_title(result, title), fontsize=12)
    fig.savefig(path, dpi=dpi)
    return path
