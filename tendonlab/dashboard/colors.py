"""Colours of the dashboard: series palette and the tendon tension colour scale (pure numpy)."""
from __future__ import annotations

import numpy as np

# Okabe-Ito: distinguishable for colour-blind viewers and on a washed-out projector.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442")

# Tension scale (low -> high), "plasma"-like but stopping before the pale yellow end so
# every colour stays visible on a light background.
TENSION_STOPS = (
    (0.00, (13, 8, 135)),
    (0.25, (106, 0, 168)),
    (0.50, (177, 42, 144)),
    (0.75, (225, 100, 98)),
    (1.00, (249, 160, 40)),
)
SLACK_RGB = (150, 150, 150)  # tension <= slack threshold: grey and drawn dashed
ACTUAL_RGB = (230, 110, 0)  # actual end-effector trail (matches the URDF's orange tip)
DESIRED_RGB = (0, 150, 80)  # desired configuration (ghost arm and its trail)


def series_color(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def hex_to_rgb(color: str) -> tuple[int, int, int]:
    color = color.lstrip("#")
    return tuple(int(color[k:k + 2], 16) for k in (0, 2, 4))  # type: ignore[return-value]


def tension_rgb(tension, f_max: float, slack_threshold: float = 0.0) -> np.ndarray:
    """uint8 RGB (k, 3) for tensions [N] on the scale 0..f_max; slack ones grey.

    Tensions at or below ``slack_threshold`` (a slack or pushing tendon, which a real
    cable cannot do) map to :data:`SLACK_RGB`; values above ``f_max`` saturate.
    """
    f = np.atleast_1d(np.asarray(tension, dtype=float))
    u = np.clip(f / max(float(f_max), 1e-12), 0.0, 1.0)
    pos = np.array([s[0] for s in TENSION_STOPS])
    rgb = np.array([s[1] for s in TENSION_STOPS], dtype=float)
    out = np.stack([np.interp(u, pos, rgb[:, c]) for c in range(3)], axis=-1)
    slack = ~(f > slack_threshold)  # also catches NaN
    out[slack] = SLACK_RGB
    return np.round(out).astype(np.uint8)


def fade(rgb, toward=(255, 255, 255), amount=None) -> np.ndarray:
    """Blend ``rgb`` toward ``toward`` by ``amount`` in [0, 1] (array: one per row)."""
    rgb = np.asarray(rgb, dtype=float)
    a = np.asarray(amount, dtype=float)[..., None]
    return np.round(rgb * (1 - a) + np.asarray(toward, float) * a).astype(np.uint8)


def tension_legend_html(f_max: float, slack_threshold: float = 0.0) -> str:
    """A horizontal colour bar with labels, for the GUI."""
    stops = ", ".join(f"rgb{c} {100 * p:.0f}%" for p, c in TENSION_STOPS)
    mid = f_max / 2
    return (
        '<div style="font-size:0.95em; line-height:1.35; padding:2px 0 4px 0">'
        '<div style="font-weight:600; margin-bottom:3px">Tendon tension f<sub>t</sub> [N]</div>'
        f'<div style="height:14px; border-radius:3px; background:linear-gradient(90deg, {stops});"></div>'
        '<div style="display:flex; justify-content:space-between; font-variant-numeric:tabular-nums">'
        f'<span>0</span><span>{mid:.3g}</span><span>&ge; {f_max:.3g}</span></div>'
        '<div style="margin-top:4px; display:flex; align-items:center; gap:6px">'
        f'<span style="display:inline-block; width:34px; height:0; border-top:4px dashed rgb{SLACK_RGB}"></span>'
        f'<span>slack (f<sub>t</sub> &le; {slack_threshold:g} N): grey, dashed</span></div>'
        '<div style="margin-top:3px; display:flex; align-items:center; gap:6px">'
        f'<span style="display:inline-block; width:34px; height:10px; background:rgba{DESIRED_RGB + (0.45,)}"></span>'
        '<span>desired pose q<sub>d</sub> (ghost)</span></div>'
        '</div>'
    )
