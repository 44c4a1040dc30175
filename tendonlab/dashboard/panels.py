"""The control panel: Run, Scene, Gains, Adaptation, Mismatch, Theory, Export folders.

Every callback only *enqueues* a runner command (or, for exports, asks the runner to run
a read in its own thread); the simulation is never touched from here. The handles show
the runner's state: :meth:`ControlPanel.apply_state` copies it into them, which is how
a change made in one browser tab (or a reset/rebuild) shows up in every tab.

Setting ``handle.value`` from Python also fires its ``on_update`` callback, with
``event.client is None``; every callback here returns early in that case, so showing a
value can never loop back into a command.
"""
from __future__ import annotations

import math
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import viser

from tendonlab.sim.runner import (
    AS_FAST_AS_POSSIBLE,
    LoadPreset,
    Pause,
    Play,
    Rebuild,
    Reset,
    Runner,
    RunnerState,
    SetAdaptation,
    SetFrozen,
    SetGain,
    SetSpeed,
    Step,
)

from .colors import tension_legend_html


@dataclass(frozen=True)
class GainInfo:
    name: str
    symbol: str
    lo: float  # slider range [lo, hi] (log scale)
    hi: float
    hint: str


GAIN_GROUPS: tuple[tuple[str, tuple[GainInfo, ...]], ...] = (
    ("Link loop  (5), (6), (13), (15)", (
        GainInfo("alpha1", "α₁", 1e-2, 1e3, "filter gain in η = ė + α₁e + α₂e_f, eq. (5)"),
        GainInfo("alpha2", "α₂", 1e-2, 1e3, "filter gain in (5) and (6)"),
        GainInfo("alpha3", "α₃", 1e-2, 1e3, "filter gain of e_f, eq. (6)"),
        GainInfo("k", "k", 1e-3, 1e2, "control gain in (6); k = (1 + k_n1 ρ²)/m₁, eq. (15)"),
        GainInfo("Ks", "Kₛ", 1e-2, 1e3, "feedback gain in the desired tension f_d, eq. (13)"),
        GainInfo("kn1", "kₙ₁", 1e-3, 1e3, "nonlinear damping gain in k, eq. (15)"),
    )),
    ("Tension loop  (41), (43)", (
        GainInfo("kf", "k_f", 1e-3, 1e3, "constant part of K_f, eq. (43)"),
        GainInfo("kn2", "kₙ₂", 1e-3, 1e3, "nonlinear damping gain in K_f, eq. (43)"),
        GainInfo("kn3", "kₙ₃", 1e-3, 1e3, "nonlinear damping gain in K_f, eq. (43)"),
        GainInfo("kn4", "kₙ₄", 1e-3, 1e3, "nonlinear damping gain in K_f, eq. (43)"),
        GainInfo("Jbar", "J̄", 1e-7, 1e-1, "known upper bound of the rotor inertia J, eq. (43)"),
    )),
    ("Actuator loop  (48), (49)", (
        GainInfo("kL", "k_L", 1e-3, 1e3, "constant part of K_L, eq. (49)"),
        GainInfo("kn5", "kₙ₅", 1e-3, 1e3, "nonlinear damping gain in K_L, eq. (49)"),
        GainInfo("kn6", "kₙ₆", 1e-3, 1e3, "nonlinear damping gain in K_L, eq. (49)"),
    )),
    ("Observer filters  (25)-(27)", (
        GainInfo("kf1", "k_f1", 1e0, 1e6, "filter gain of A₀, eq. (26)"),
        GainInfo("kf2", "k_f2", 1e1, 1e9, "filter gain of A₀, eq. (26)"),
    )),
)
ADAPTATION = (
    GainInfo("Gamma", "Γ", 1e-5, 1e2, "adaptation rate of φ̂_r (link parameters), eq. (14)"),
    GainInfo("Gamma1", "Γ₁", 1e-12, 1e-2, "adaptation rate of φ̂₁ = [J; B] estimate, eq. (44)"),
    GainInfo("Gamma2", "Γ₂", 1e-5, 1e3, "adaptation rate of φ̂₂ = [1/J; B/J] estimate, eq. (50)"),
)
USER_EDIT_HOLD_S = 0.8  # [s] don't overwrite a control the user touched this recently
TEXT_COMMIT_S = 0.5  # [s] a typed value is applied this long after the last keystroke
FASTEST = "as fast as possible"
SPEEDS: dict[str, float] = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "5×": 5.0,
                            "10×": 10.0, FASTEST: AS_FAST_AS_POSSIBLE}


def speed_label(speed: float) -> str:
    if math.isinf(speed):
        return FASTEST
    for label, v in SPEEDS.items():
        if abs(v - speed) <= 1e-9 * speed:
            return label
    return f"{speed:g}×"  # don't overwrite a control the user touched this recently


def fmt(v: float) -> str:
    """Compact real-value text: 1.5, 2.5e+05, 1e-07 (4 significant digits)."""
    return f"{float(v):.4g}"


def decade_marks(lo_exp: float, hi_exp: float) -> tuple:
    marks = []
    span = hi_exp - lo_exp
    every = 1 if span <= 5 else 2 if span <= 10 else 3
    e0 = math.ceil(lo_exp)
    for e in range(e0, math.floor(hi_exp) + 1):
        if (e - e0) % every:
            continue
        label = f"{10.0 ** e:g}" if -3 <= e <= 4 else f"1e{e}"
        marks.append((float(e), label))
    return tuple(marks)


class LogControl:
    """A log-scaled control: a text box with the real value (editable) and a slider over
    log10(value) below it. ``on_change(value)`` is called for user edits only."""

    def __init__(self, gui: viser.GuiApi, info: GainInfo, value: float,
                 on_change: Callable[[float], None]):
        self.info = info
        self.on_change = on_change
        self.lo_exp = math.log10(min(info.lo, value / 10))
        self.hi_exp = math.log10(max(info.hi, value * 10))
        self.last_user_edit = -math.inf
        self._timer: threading.Timer | None = None
        self._timer_lock = threading.Lock()
        self.text = gui.add_text(info.symbol, fmt(value), hint=f"{info.name}: {info.hint}")
        self.slider = gui.add_slider(
            f"log₁₀ {info.symbol}", min=round(self.lo_exp, 2), max=round(self.hi_exp, 2), step=0.01,
            initial_value=self._clip(math.log10(value)), marks=decade_marks(self.lo_exp, self.hi_exp),
            hint=f"drag: {info.name} on a log scale")
        self.text.on_update(self._from_text)
        self.slider.on_update(self._from_slider)
        self.value = float(value)

    def _clip(self, e: float) -> float:
        return float(min(max(round(e, 2), round(self.lo_exp, 2)), round(self.hi_exp, 2)))

    def _from_slider(self, event) -> None:
        if event.client is None:
            return
        self.last_user_edit = time.monotonic()
        v = float(10.0 ** self.slider.value)
        v = float(f"{v:.4g}")
        self.value = v
        self.text.value = fmt(v)
        self.on_change(v)

    def _from_text(self, event) -> None:
        """Typed values are applied TEXT_COMMIT_S after the last keystroke: typing "1e-7"
        must not apply "1" on the way."""
        if event.client is None:
            return
        self.last_user_edit = time.monotonic()
        with self._timer_lock:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(TEXT_COMMIT_S, self._commit_text)
            self._timer.daemon = True
            self._timer.start()

    def _commit_text(self) -> None:
        self.last_user_edit = time.monotonic()
        try:
            v = float(self.text.value.strip().replace(",", "."))
        except ValueError:
            return  # not a number (yet): keep the last applied value
        if not (v > 0 and math.isfinite(v)):
            return  # gains and rates are > 0
        self.value = v
        self.slider.value = self._clip(math.log10(v))
        self.on_change(v)

    def show(self, v: float, force: bool = False) -> bool:
        """Display the runner's value unless the user is editing this control; returns
        False if it was held back (the caller retries later)."""
        v = float(v)
        if not force and time.monotonic() - self.last_user_edit < USER_EDIT_HOLD_S:
            return self.value == v
        if self.value == v and not force:
            return True
        self.value = v
        self.text.value = fmt(v)
        self.slider.value = self._clip(math.log10(v)) if v > 0 else self.slider.min
        return True


def _set_if_changed(handle, attr: str, value) -> None:
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


def _preset_names() -> list[str]:
    try:
        from tendonlab.presets import list_presets

        return [p.stem for p in list_presets()]
    except Exception:
        return []


def _r(x) -> list:
    """Rounded plain lists for overrides (and for a clean exported TOML)."""
    return np.round(np.asarray(x, dtype=float), 6).tolist()


def _trajectory_overrides(base, kind: str, amp: float, freq: float) -> dict[str, Any]:
    """Overrides of the trajectory of ``base`` (the preset as loaded) for the GUI's kind,
    amplitude scale and frequency scale. Absolute (repeated changes never compound) and
    complete for the target kind (the run being replaced may have had the other kind).

    sinusoid -> point_to_point: waypoints offset ± amplitude, moves of 0.4 period and
    holds of 0.1 period; point_to_point -> sinusoid: about the waypoints' mean with half
    their spread, one period per waypoint cycle.
    """
    tr = base.trajectory
    n = base.n if hasattr(base, "n") else len(base.joints)

    def arr(name, default):
        v = getattr(tr, name, None)
        return np.asarray(default if v is None else v, dtype=float) * np.ones(n)

    freq = max(freq, 1e-3)
    if tr.kind == "sinusoid":
        offset, amplitude = arr("offset", 0.0), arr("amplitude", 0.3)
        omega, phase = arr("omega", 1.0), arr("phase", 0.0)
        if kind == "sinusoid":
            return {"trajectory.kind": "sinusoid", "trajectory.offset": _r(offset),
                    "trajectory.amplitude": _r(amplitude * amp), "trajectory.omega": _r(omega * freq),
                    "trajectory.phase": _r(phase)}
        period = 2 * math.pi / float(np.mean(omega)) if float(np.mean(omega)) > 0 else 5.0
        wps = [_r(offset + amp * amplitude), _r(offset - amp * amplitude)]
        return {"trajectory.kind": "point_to_point", "trajectory.waypoints": wps,
                "trajectory.segment_time": round(0.4 * period / freq, 6),
                "trajectory.hold_time": round(0.1 * period / freq, 6)}
    wps = np.asarray(tr.waypoints, dtype=float)
    center = wps.mean(axis=0)
    seg, hold = float(tr.segment_time), float(tr.hold_time)
    if kind == "point_to_point":
        return {"trajectory.kind": "point_to_point",
                "trajectory.waypoints": [_r(w) for w in center + amp * (wps - center)],
                "trajectory.segment_time": round(seg / freq, 6), "trajectory.hold_time": round(hold / freq, 6)}
    half = 0.5 * (wps.max(axis=0) - wps.min(axis=0))
    omega = 2 * math.pi / (len(wps) * (seg + hold))
    return {"trajectory.kind": "sinusoid", "trajectory.offset": _r(center),
            "trajectory.amplitude": _r(amp * half), "trajectory.omega": _r([omega * freq] * n),
            "trajectory.phase": _r([0.0] * n)}


class ControlPanel:
    """Builds the GUI folders in the main (right-hand) control panel."""

    def __init__(self, server: viser.ViserServer, runner: Runner, base_preset, *,
                 notify: Callable[[str, str, str], None], rebuild_delay_s: float = 0.35):
        self.server = server
        self.runner = runner
        self.base_preset = base_preset
        self.notify = notify
        self.rebuild_delay_s = rebuild_delay_s
        self._rebuild_timer: threading.Timer | None = None
        self._timer_lock = threading.Lock()
        self.last_state_version = -1
        gui = server.gui
        state = runner.state
        self.gains: dict[str, LogControl] = {}
        self.adapt: dict[str, LogControl] = {}

        # ------------------------------------------------------------------ Run
        with gui.add_folder("Run", expand_by_default=True):
            self.status = gui.add_html(self._status_md(state))
            self.run_buttons = gui.add_button_group("Control", ("Play", "Pause", "Step", "Reset"),
                                                    hint="Play / pause / one 20 ms step / back to t = 0")
            self.run_buttons.on_click(self._on_run_button)
            self.sim_time = gui.add_text("Sim time", "0.000 s", disabled=True)
            self.rtf = gui.add_text("Real-time factor", "–", disabled=True,
                                    hint="achieved simulated-time / wall-time; headroom = what the machine could do")
            self._speeds = dict(SPEEDS)
            label = speed_label(state.speed)
            self._speeds.setdefault(label, state.speed)
            self.speed = gui.add_dropdown("Speed", tuple(self._speeds), initial_value=label,
                                          hint="target real-time factor; 'as fast as possible' shows the headroom")
            self.speed.on_update(self._on_speed)
            names = _preset_names()
            cur = Path(getattr(base_preset, "file", "preset")).stem
            if cur not in names:
                names = [cur, *names]
            self.preset_dd = gui.add_dropdown("Preset", tuple(names), initial_value=cur,
                                              hint="load another preset (resets the run)")
            self.preset_dd.on_update(self._on_preset)
            kind = getattr(getattr(base_preset, "trajectory", None), "kind", "sinusoid")
            self.traj_dd = gui.add_dropdown("Trajectory", ("sinusoid", "point_to_point"), initial_value=kind,
                                            hint="desired trajectory q_d(t) (resets the run)")
            self.traj_dd.on_update(self._on_rebuild_control)
            self.amp = gui.add_slider("Amplitude ×", min=0.0, max=2.0, step=0.05, initial_value=1.0,
                                      hint="scales the preset's amplitude / waypoint spread (resets)")
            self.amp.on_update(self._on_rebuild_control)
            self.freq = gui.add_slider("Frequency ×", min=0.1, max=3.0, step=0.05, initial_value=1.0,
                                       hint="scales the preset's ω (or shortens the moves) (resets)")
            self.freq.on_update(self._on_rebuild_control)

        # ---------------------------------------------------------------- Scene
        with gui.add_folder("Scene", expand_by_default=True):
            f0 = self._default_tension_scale(base_preset)
            self.legend = gui.add_html(tension_legend_html(f0))
            self.tension_max = gui.add_number("Colour max [N]", f0, min=0.1, step=0.1,
                                              hint="tension at the top of the colour scale")
            self.tension_max.on_update(lambda ev: self._on_tension_max())
            self.show_ghost = gui.add_checkbox("Desired pose (ghost)", True)
            self.show_trails = gui.add_checkbox("End-effector trails", True,
                                                hint="orange: actual, green: desired")

        # ---------------------------------------------------------------- Gains
        with gui.add_folder("Gains", expand_by_default=True):
            gui.add_markdown("Take effect at once (no reset).")
            for gi, (title, infos) in enumerate(GAIN_GROUPS):
                with gui.add_folder(title, expand_by_default=gi == 0):
                    for info in infos:
                        v = float(state.gains.get(info.name, 1.0))
                        self.gains[info.name] = LogControl(
                            gui, info, v, lambda val, name=info.name: self.runner.submit(SetGain(name, val)))

        # ----------------------------------------------------------- Adaptation
        with gui.add_folder("Adaptation", expand_by_default=False):
            for info in ADAPTATION:
                v = float(state.adaptation.get(info.name, 1.0))
                self.adapt[info.name] = LogControl(
                    gui, info, v, lambda val, name=info.name: self.runner.submit(SetAdaptation(name, val)))
            self.frozen = gui.add_checkbox("Freeze adaptation", bool(state.frozen),
                                           hint="hold every estimate φ̂ at its current value")
            self.frozen.on_update(self._on_frozen)

        # ------------------------------------------------------------- Mismatch
        mis = getattr(base_preset, "mismatch", None)
        with gui.add_folder("Mismatch", expand_by_default=False):
            gui.add_markdown("Initial estimate error and payload. **Changing these resets the run.**")
            self.link_pct = gui.add_slider("Link params [%]", min=-80.0, max=200.0, step=5.0,
                                           initial_value=float(getattr(mis, "link_percent", 0.0)),
                                           hint="φ̂_r(0) = (1 + %/100) φ_r(nominal)")
            self.act_pct = gui.add_slider("Actuator params [%]", min=-80.0, max=200.0, step=5.0,
                                          initial_value=float(getattr(mis, "actuator_percent", 0.0)),
                                          hint="φ̂₁(0), φ̂₂(0) likewise")
            self.payload = gui.add_slider("Payload [kg]", min=0.0, max=2.0, step=0.05,
                                          initial_value=float(getattr(mis, "payload_mass", 0.0)),
                                          hint="point mass at the end effector: the true arm changes, "
                                               "the controller's model does not")
            for h in (self.link_pct, self.act_pct, self.payload):
                h.on_update(self._on_rebuild_control)

        # --------------------------------------------------------------- Theory
        with gui.add_folder("Theory", expand_by_default=False):
            self.theory = gui.add_html(self._conditions_md(state.conditions))

        # --------------------------------------------------------------- Export
        with gui.add_folder("Export", expand_by_default=False):
            b = gui.add_button("Run as NPZ", icon=viser.Icon.DOWNLOAD, hint="sim.history().save()")
            b.on_click(lambda ev: self._export(ev, "npz"))
            b = gui.add_button("Run as CSV", icon=viser.Icon.DOWNLOAD, hint="sim.history().to_csv()")
            b.on_click(lambda ev: self._export(ev, "csv"))
            b = gui.add_button("Settings as preset TOML", icon=viser.Icon.DOWNLOAD,
                               hint="the current gains and settings, loadable with --preset")
            b.on_click(lambda ev: self._export(ev, "toml"))

        self.apply_state(state, force=True)

    # -------------------------------------------------------------- callbacks
    def _on_run_button(self, event) -> None:
        if event.client is None:
            return
        cmd = {"Play": Play, "Pause": Pause, "Step": Step, "Reset": Reset}[self.run_buttons.value]
        self.runner.submit(cmd())

    def _on_speed(self, event) -> None:
        if event.client is None:
            return
        self.runner.submit(SetSpeed(self._speeds[self.speed.value]))

    def _on_frozen(self, event) -> None:
        if event.client is None:
            return
        self.runner.submit(SetFrozen(bool(self.frozen.value)))

    def _on_tension_max(self) -> None:
        self.legend.content = tension_legend_html(max(float(self.tension_max.value), 0.1))

    def _on_preset(self, event) -> None:
        if event.client is None:
            return
        name = self.preset_dd.value
        try:
            from tendonlab.presets import load_preset

            preset = load_preset(name)
        except Exception as exc:
            self.notify("Cannot load preset", f"{name}: {exc}", "red")
            return
        self.set_base_preset(preset)
        self.runner.submit(LoadPreset(preset))

    def _on_rebuild_control(self, event) -> None:
        if event.client is None:
            return
        with self._timer_lock:  # debounce: one rebuild after the user stops dragging
            if self._rebuild_timer is not None:
                self._rebuild_timer.cancel()
            self._rebuild_timer = threading.Timer(self.rebuild_delay_s, self._send_rebuild)
            self._rebuild_timer.daemon = True
            self._rebuild_timer.start()

    def rebuild_overrides(self) -> dict[str, Any]:
        ov = {
            "mismatch.link_percent": float(self.link_pct.value),
            "mismatch.actuator_percent": float(self.act_pct.value),
            "mismatch.payload_mass": float(self.payload.value),
        }
        try:
            ov.update(_trajectory_overrides(self.base_preset, self.traj_dd.value,
                                            float(self.amp.value), float(self.freq.value)))
        except Exception as exc:  # a preset without a usable trajectory: keep it
            self.notify("Trajectory unchanged", str(exc), "yellow")
        return ov

    def _send_rebuild(self) -> None:
        self.runner.submit(Rebuild(None, self.rebuild_overrides()))

    def _export(self, event, kind: str) -> None:
        client = event.client
        if client is None:
            return
        stem = Path(getattr(self.base_preset, "file", "run")).stem or "run"
        try:
            if kind == "toml":
                text = self.runner.call(lambda sim: sim.current_preset().to_toml())
                client.send_file_download(f"{stem}_settings.toml", text.encode(), save_immediately=True)
                return
            result = self.runner.call(lambda sim: sim.history(), timeout=60)
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / f"{stem}_run.{kind}"
                if kind == "npz":
                    result.save(path)
                else:
                    result.to_csv(path)
                if not path.exists():  # an implementation may add its own suffix
                    found = sorted(Path(tmp).glob(f"{stem}_run*"))
                    path = found[0]
                client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
        except Exception as exc:
            client.add_notification("Export failed", f"{type(exc).__name__}: {exc}", color="red",
                                    auto_close_seconds=8.0)

    # -------------------------------------------------------------- display
    def _default_tension_scale(self, preset) -> float:
        """A round number above the initial tensions (and 3 lambda0) [N]."""
        lam = float(getattr(getattr(preset, "pretension", None), "lambda0", 10.0) or 10.0)
        snap = self.runner.snapshot
        f_max = float(np.max(snap.tension)) if snap is not None and len(snap.tension) else 0.0
        raw = max(3.0 * lam, 1.5 * f_max, 1.0)
        mag = 10 ** math.floor(math.log10(raw))
        for f in (1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
            if raw <= f * mag:
                return float(f * mag)
        return float(raw)

    def set_base_preset(self, preset) -> None:
        """A newly loaded preset: reset the trajectory/mismatch controls to its values."""
        self.base_preset = preset
        tr = getattr(preset, "trajectory", None)
        mis = getattr(preset, "mismatch", None)
        self.traj_dd.value = getattr(tr, "kind", "sinusoid")
        self.amp.value = 1.0
        self.freq.value = 1.0
        self.link_pct.value = float(getattr(mis, "link_percent", 0.0))
        self.act_pct.value = float(getattr(mis, "actuator_percent", 0.0))
        self.payload.value = float(getattr(mis, "payload_mass", 0.0))

    def reset_tension_scale(self, preset) -> None:
        """A new robot/preset is shown: pick a colour scale for its tensions."""
        self.tension_max.value = self._default_tension_scale(preset)
        self._on_tension_max()

    def _status_md(self, st: RunnerState) -> str:
        """Status line (HTML): running / paused / diverged, and the preset's name."""
        import html

        name = html.escape(getattr(st.preset, "name", "") or "")
        if st.diverged:
            head = ('<span style="color:#c92a2a; font-weight:700">&#9632; Diverged &mdash; paused.</span> '
                    "Press <b>Reset</b>.")
        elif st.running:
            head = '<span style="color:#2b8a3e; font-weight:700">&#9654; Running</span>'
        else:
            head = '<span style="color:#e67700; font-weight:700">&#10074;&#10074; Paused</span>'
        return (f'<div style="font-size:1.05em; line-height:1.4; padding:2px 0 4px 2px">{head}'
                f'<br><span style="opacity:0.8">{name}</span></div>')

    @staticmethod
    def _conditions_md(conditions) -> str:
        """The gain conditions as HTML: green ✓ holds, red ✗ fails, amber ? cannot be
        certified (sim.gain_conditions(), recomputed by the runner after each change)."""
        import html

        if not conditions:
            return "<i>No gain conditions available.</i>"
        rows = ['<div style="font-size:0.95em; line-height:1.35">'
                "Conditions of the theorem, for the current gains:"]
        for c in conditions:
            holds = getattr(c, "holds", None)
            color, mark = (("#2b8a3e", "✓ holds") if holds is True else ("#c92a2a", "✗ fails")
                           if holds is False else ("#e67700", "? cannot be certified"))
            name = html.escape(str(getattr(c, "name", "?")))
            text = html.escape(str(getattr(c, "text", "")))
            detail = html.escape(str(getattr(c, "detail", "") or ""))
            rows.append(
                f'<div style="margin:6px 0 0 0; padding-left:6px; border-left:4px solid {color}">'
                f'<b>{name}</b> <span style="color:{color}; font-weight:700">{mark}</span><br>{text}'
                + (f'<br><span style="opacity:0.75; font-size:0.92em">{detail}</span>' if detail else "")
                + "</div>")
        rows.append("</div>")
        return "".join(rows)

    def apply_state(self, st: RunnerState, force: bool = False) -> None:
        """Show the runner's state in every control (cheap when nothing changed)."""
        if st.version == self.last_state_version and not force:
            return
        done = True
        _set_if_changed(self.status, "content", self._status_md(st))
        for name, ctl in self.gains.items():
            if name in st.gains:
                done &= ctl.show(st.gains[name], force=force)
        for name, ctl in self.adapt.items():
            if name in st.adaptation:
                done &= ctl.show(st.adaptation[name], force=force)
        self.frozen.value = bool(st.frozen)
        label = speed_label(st.speed)
        if label not in self._speeds:  # a speed set from Python (e.g. 3x): show it as an option
            self._speeds[label] = st.speed
            self.speed.options = tuple(self._speeds)
        self.speed.value = label
        _set_if_changed(self.theory, "content", self._conditions_md(st.conditions))
        # A control held back (the user is dragging it) is shown at a later tick.
        self.last_state_version = st.version if done else -1

    def update_readouts(self, snapshot, stats, st: RunnerState) -> None:
        t = float(getattr(snapshot, "t", 0.0))
        self.sim_time.value = f"{t:8.3f} s"
        if not st.running:
            self.rtf.value = "paused"
        else:
            rtf = stats.rtf
            head = stats.compute_rtf
            txt = "–" if not math.isfinite(rtf) else f"{rtf:.2f}×"
            if math.isfinite(head):
                txt += f"   (headroom {head:.1f}×)"
            self.rtf.value = txt
