"""The tendonlab dashboard: a viser app around a :class:`~tendonlab.sim.runner.Runner`.

``serve(preset)`` is what ``tendonlab serve`` calls. Layout: plots docked on the left,
the 3D scene in the middle, the controls on the right. Every browser tab sees the same
simulation (the scene and the GUI are server-wide).

Threads: the runner thread advances the simulation; one display thread here pushes the
scene (<= 30 Hz), the plots (~12 Hz) and the readouts (~5 Hz) from the runner's
read-only publications; GUI callbacks (viser's thread pool) only enqueue commands.
"""
from __future__ import annotations

import ipaddress
import math
import queue
import socket
import sys
import threading
import time
import webbrowser
from types import SimpleNamespace
from pathlib import Path

import viser

from tendonlab.sim.runner import Runner, RunnerEvent

from .panels import ControlPanel
from .plots import PlotPanel
from .scene import ArmScene
from .timing import RateLimiter


# Larger chart titles and legends than viser's defaults: readable on a projector.
LECTURE_CSS = """<style>
.uplot .u-title { font-size: 1.02em !important; font-weight: 650 !important; }
.uplot .u-legend { font-size: 0.86em !important; }
</style>"""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and names resolving to them (e.g. localhost)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def _resolve_preset(preset):
    if isinstance(preset, (str, Path)):
        from tendonlab.presets import load_preset

        return load_preset(preset)
    return preset


def _scene_signature(preset) -> tuple:
    """What the 3D scene depends on (a new one is built when this changes)."""
    tendons = tuple(
        (getattr(t, "rotor_joint", None), repr(getattr(t, "path", ()))) for t in preset.tendons)
    payload = float(getattr(getattr(preset, "mismatch", None), "payload_mass", 0.0) or 0.0)
    return (str(preset.urdf), tuple(preset.joints), tendons, payload)


class Dashboard:
    """A running dashboard (server + runner + display thread). Use :func:`serve`.

    Args:
        preset: a Preset, or a preset name / path.
        host, port: where to listen; 127.0.0.1 by default (port 0 picks a free port).
        runner: an existing (not started) Runner to display instead of building one.
        sim_factory: passed to the Runner (default: Simulation).
        speed, playing: initial pacing and play state.
        scene_hz, plot_hz, readout_hz: display rates.
        plot_window_s, plot_points: rolling plot window [s] and points per series per push.
        plots_width, controls_width: widths of the docked plot and control panels [px]
            (defaults suit a 1600x900 projector).
        verbose: viser's connection log (viser prints its address banner regardless).
    """

    def __init__(self, preset, *, host: str = "127.0.0.1", port: int = 8080,
                 runner: Runner | None = None, sim_factory=None, speed: float = 1.0,
                 playing: bool = True, scene_hz: float = 30.0, plot_hz: float = 12.0,
                 readout_hz: float = 5.0, plot_window_s: float = 10.0, plot_points: int = 500,
                 plots_width: int = 560, controls_width: int = 400, verbose: bool = True):
        # Hand the GIL over every 1 ms instead of 5 ms: a gain command enqueued by a GUI
        # callback wakes the runner thread at once (restored by stop()).
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, 0.001))
        if not is_loopback(host):
            print(f"tendonlab: WARNING: serving on {host!r}, which is not a loopback address: anyone "
                  "who can reach this machine can watch and drive the simulation.", file=sys.stderr)
        preset = _resolve_preset(preset) if runner is None else runner.state.preset
        self.runner = runner or Runner(preset, sim_factory=sim_factory, pacing=True, speed=speed,
                                       playing=playing)
        self.server = viser.ViserServer(host=host, port=port, label="tendonlab", verbose=verbose)
        try:
            self._build(host, scene_hz, plot_hz, readout_hz, plot_window_s, plot_points,
                        plots_width, controls_width)
        except BaseException:  # don't leave a half-built server holding the port
            self.server.stop()
            self.runner.stop()
            raise

    def _build(self, host, scene_hz, plot_hz, readout_hz, plot_window_s, plot_points,
               plots_width, controls_width) -> None:
        self.host = host
        self.port = self.server.get_port()
        self._events: queue.Queue[RunnerEvent] = queue.Queue()
        self._diverge_notes: list = []
        self._stop = threading.Event()
        self.scene_rl = RateLimiter(scene_hz)
        self.plot_rl = RateLimiter(plot_hz)
        self.readout_rl = RateLimiter(readout_hz)
        self.plot_window_s = plot_window_s
        self.plot_points = plot_points
        self.display_cpu_s = 0.0  # CPU time of the display thread (time.thread_time)
        self.scene_pushes = 0

        self._setup_theme_and_scene()
        state = self.runner.state
        self.panel = ControlPanel(self.server, self.runner, state.preset, notify=self._notify_all)
        self._plot_panel = self.server.gui.add_panel()
        self._plot_tab = self._plot_panel.add_tab(f"Live plots  (last {plot_window_s:g} s)",
                                                  viser.Icon.CHART_LINE)
        with self._plot_tab:
            self.server.gui.add_html(LECTURE_CSS)
        self.plots = self._make_plots(state.preset)
        self._plot_panel.dock_left()
        self._plot_panel.set_width(plots_width)
        self.server.gui.main_panel.dock_right()
        self.server.gui.main_panel.set_width(controls_width)
        self._scene_gen = 0
        self.scene = ArmScene(self.server, state.preset, prefix="/tendonlab0")
        self._scene_sig = _scene_signature(state.preset)
        self._preset_shown = state.preset

        self.runner.add_listener(self._events.put)
        self.server.on_client_connect(self._on_connect)
        self._thread = threading.Thread(target=self._loop, name="tendonlab-display", daemon=True)
        self.runner.start()
        self._thread.start()

    # ------------------------------------------------------------------ setup
    @property
    def url(self) -> str:
        host = self.host
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}"

    def _setup_theme_and_scene(self) -> None:
        s = self.server
        s.gui.configure_theme(
            titlebar_content=None, control_width="large", dark_mode=False, show_logo=False,
            show_share_button=False, brand_color=(0, 114, 178))
        s.scene.set_up_direction("+z")
        # No shadow maps: viser's default shadow-casting light draws every caster again per
        # shadow cascade, 88 draw calls per frame instead of 28 on two_link (three.js
        # renderer.info). That is less work per frame for classroom machines without GPU
        # acceleration; in headless Chromium (software WebGL) the slider latency stayed
        # within its run-to-run spread (1.0-1.4 s), see the issue notes. The arm reads as
        # well without its floor shadow. The environment map stays: without it the links
        # render almost black.
        s.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.scene_nodes = []  # static scene nodes (grids)
        self.scene_nodes.append(s.scene.add_grid("/floor", width=2.0, height=1.2, plane="xy", cell_size=0.1, section_size=0.5,
                         cell_color=(215, 215, 220), section_color=(150, 150, 160), position=(0.1, 0.0, 0.0)))
        self.scene_nodes.append(s.scene.add_grid("/backdrop", width=2.0, height=1.4, plane="xz", cell_size=0.1, section_size=0.5,
                         cell_color=(225, 228, 235), section_color=(170, 175, 190), shadow_opacity=0.0,
                         position=(0.1, 0.2, 0.7)))
        cam = s.initial_camera
        cam.position = (0.13, -1.5, 0.66)
        cam.look_at = (0.13, 0.0, 0.5)
        cam.up = (0.0, 0.0, 1.0)
        cam.fov = 50.0 * math.pi / 180.0

    def _make_plots(self, preset) -> PlotPanel:
        return PlotPanel(self.server, tuple(preset.joints), len(preset.tendons),
                         window_s=self.plot_window_s, max_points=self.plot_points,
                         container=self._plot_tab, height=98)

    def _on_connect(self, client) -> None:
        st = self.runner.state
        if st.diverged:
            self._diverge_notes.append(self._diverge_note(client, st.divergence or "diverged"))

    # -------------------------------------------------------------- notices
    def _diverge_note(self, client, message: str):
        return client.add_notification(
            "Simulation diverged — paused",
            f"{message}\nThe page stays live: press Reset (Run folder) to start again, "
            "or change the gains first.",
            color="red", with_close_button=True, auto_close_seconds=None)

    def _notify_all(self, title: str, body: str, color: str = "yellow") -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title, body, color=color, auto_close_seconds=8.0)

    def _handle_event(self, ev: RunnerEvent) -> None:
        if ev.kind == "diverged":
            for client in self.server.get_clients().values():
                self._diverge_notes.append(self._diverge_note(client, ev.message))
        elif ev.kind in ("reset", "rebuilt"):
            for h in self._diverge_notes:
                try:
                    h.remove()
                except Exception:
                    pass
            self._diverge_notes = []
        elif ev.kind == "error":
            self._notify_all("tendonlab", ev.message.strip().splitlines()[-1][:400], "yellow")

    # ---------------------------------------------------------------- display
    def _rebuild_view(self, preset) -> None:
        if getattr(preset, "file", None) != getattr(self._preset_shown, "file", None):
            self.panel.reset_tension_scale(preset)
        sig = _scene_signature(preset)
        if sig != self._scene_sig:
            self.scene.remove()
            self._scene_gen += 1
            self.scene = ArmScene(self.server, preset, prefix=f"/tendonlab{self._scene_gen}")
            self._scene_sig = sig
        if (len(preset.joints), len(preset.tendons)) != (self.plots.n, self.plots.m):
            self.plots.remove()
            self.plots = self._make_plots(preset)
        self._preset_shown = preset
        self._last_pose_key = None

    def _loop(self) -> None:
        while not self._stop.is_set():
            c0 = time.thread_time()
            try:
                self._tick()
            except Exception:  # keep the page alive whatever happens
                import traceback

                traceback.print_exc()
                time.sleep(0.2)
            self.display_cpu_s += time.thread_time() - c0
            self._stop.wait(0.004)

    def _tick(self) -> None:
        runner = self.runner
        while True:
            try:
                self._handle_event(self._events.get_nowait())
            except queue.Empty:
                break
        st = runner.state
        if st.preset is not self._preset_shown:
            self._rebuild_view(st.preset)
        self.panel.apply_state(st)
        if not self.server.get_clients():
            return  # nobody watching: the GUI state is kept, nothing is pushed
        now = time.perf_counter()
        snap = runner.snapshot
        if self.scene_rl.ready(now):
            pose = self._pose(snap)
            key = (pose.t, st.generation, self.panel.show_ghost.value, self.panel.show_trails.value,
                   self.panel.tension_max.value) if pose is not None else None
            if pose is not None and key != self._last_pose_key:
                self.scene.update(pose, f_max=max(float(self.panel.tension_max.value), 0.1),
                                  show_ghost=bool(self.panel.show_ghost.value),
                                  show_trails=bool(self.panel.show_trails.value))
                self._last_pose_key = key
                self.scene_pushes += 1
        if self.plot_rl.ready(now):
            samples = runner.samples(self.plot_window_s, max_points=self.plot_points,
                                     keys=("t", "e", "eta_f", "eta_L", "tension", "tau_a",
                                           "phi_r_hat", "phi_1_hat", "phi_2_hat"))
            last_t = float(samples["t"][-1]) if samples else None
            if snap is not None and (last_t != self._plots_t or self.plots.generation != st.generation):
                if self.plots.update(samples, snap, st.generation):
                    self._plots_t = last_t
        if self.readout_rl.ready(now) and snap is not None:
            self.panel.update_readouts(snap, runner.stats, st)

    _plots_t = None
    _last_pose_key = None

    def _pose(self, snap):
        """The newest state for the 3D view: the last logged sample (logged every ~1 ms
        of simulated time, cheap) or, if newer, the last published Snapshot."""
        row = self.runner.buffer.last(("t", "q", "q_d", "theta", "tension"))
        if row is None or (snap is not None and float(snap.t) > float(row["t"])):
            return snap
        return SimpleNamespace(t=float(row["t"]), q=row["q"], q_d=row["q_d"], theta=row["theta"],
                               tension=row["tension"])

    # ------------------------------------------------------------------- stop
    def stop(self) -> None:
        """Stop the display thread, the runner and the server (frees the port)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.runner.stop()
        self.server.stop()
        sys.setswitchinterval(self._switch_interval)

    def __enter__(self) -> "Dashboard":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def serve(preset, host: str = "127.0.0.1", port: int = 8080, open_browser: bool = False, *,
          block: bool = True, **kwargs) -> Dashboard:
    """Start the dashboard for ``preset`` (a Preset, name or path) and print its URL.

    With ``block=True`` (the CLI) this waits until Ctrl-C, then stops cleanly and frees
    the port; with ``block=False`` it returns the running :class:`Dashboard` (call
    ``.stop()``). Never opens share links or tunnels.
    """
    dash = Dashboard(preset, host=host, port=port, **kwargs)
    print(f"tendonlab dashboard: {dash.url}   (Ctrl-C to stop)", flush=True)
    if open_browser:
        webbrowser.open(dash.url)
    if not block:
        return dash
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\ntendonlab: stopping…", file=sys.stderr)
    finally:
        dash.stop()
    return dash
