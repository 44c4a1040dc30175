"""Measure the dashboard with one headless browser connected (plots and scene updating).

    python -m tendonlab.dashboard.measure [--preset two_link] [--seconds 5] [--presses 15]
                                          [--gl swiftshader|llvmpipe|both]

Reports:
* achieved real-time factor at 1x, and the headroom: the real-time factor when running
  "as fast as possible" (browser connected, plots + scene pushed as usual);
* server CPU share at 1x, from ``time.process_time`` deltas of this process, split into
  the simulation thread (``Runner.cpu_s``), the display thread (scene/plot/readout
  pushes, ``Dashboard.display_cpu_s``) and the rest (viser's event loop: serialising
  and sending messages);
* latency from a slider key press in the browser to the first controller step that
  used the new gain (``CommandRecord.t_first_step``), median and max over ``presses``.

The browser runs in another process (Chromium) and is not counted in the CPU figures.

``--gl`` picks how that browser renders WebGL without a GPU (see
:mod:`tendonlab.dashboard.browser`): ``swiftshader`` with software compositing, where
each WebGL frame is read back on the page's main thread and input waits for it, or
``llvmpipe`` with GPU compositing, where the page's main thread stays free while the
frame is drawn, as with a real GPU. The default measures both, one after the other.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import asdict, dataclass

from tendonlab.sim.runner import AS_FAST_AS_POSSIBLE, SetGain


@dataclass
class Measurement:
    preset: str
    gl: str  # "swiftshader" or "llvmpipe" (tendonlab.dashboard.browser)
    webgl_renderer: str  # what the page reported
    seconds: float
    rtf_1x: float  # achieved real-time factor at speed 1x
    headroom_rtf: float  # real-time factor when running as fast as possible
    compute_rtf_1x: float  # sim seconds per wall second spent inside advance() at 1x
    cpu_total: float  # process CPU share at 1x [fraction of one core]
    cpu_sim: float  # ... of which the simulation thread
    cpu_display: float  # ... the display thread (scene + plots + readouts)
    cpu_other: float  # ... the rest (viser event loop, websocket)
    plot_push_hz: float
    scene_push_hz: float
    latency_median_ms: float  # key press in the browser -> controller uses the value
    latency_max_ms: float
    latency_browser_median_ms: float  # key press -> GUI callback enqueued the command
    latency_server_median_ms: float  # enqueued -> first controller step with it
    latency_server_max_ms: float
    latencies_ms: list
    quiet_latency_median_ms: float  # same, 3D scene hidden, scene/plot pushes at 0.5 Hz
    quiet_latency_max_ms: float
    quiet_latencies_ms: list

    def report(self) -> str:
        lat = ", ".join(f"{v:.1f}" for v in self.latencies_ms)
        return "\n".join([
            f"tendonlab dashboard measurement ({self.preset}, one headless browser, {self.seconds:g} s windows)",
            f"  browser WebGL: {self.gl} ({self.webgl_renderer})",
            f"  real-time factor at 1x            : {self.rtf_1x:.2f}",
            f"  headroom (as fast as possible)    : {self.headroom_rtf:.2f}x real time",
            f"  compute RTF inside advance() at 1x: {self.compute_rtf_1x:.2f}",
            f"  server CPU at 1x                  : {100 * self.cpu_total:.1f} % of a core",
            f"    simulation thread               : {100 * self.cpu_sim:.1f} %",
            f"    display thread (scene + plots)  : {100 * self.cpu_display:.1f} %",
            f"    viser event loop / other        : {100 * self.cpu_other:.1f} %",
            f"  pushes: plots {self.plot_push_hz:.1f} Hz, scene {self.scene_push_hz:.1f} Hz",
            f"  slider -> controller latency      : median {self.latency_median_ms:.1f} ms, "
            f"max {self.latency_max_ms:.1f} ms (target < 50 ms)",
            f"    key press -> GUI callback       : median {self.latency_browser_median_ms:.1f} ms (browser + websocket)",
            f"    callback -> controller step     : median {self.latency_server_median_ms:.1f} ms, "
            f"max {self.latency_server_max_ms:.1f} ms (runner)",
            f"    all [ms]: {lat}",
            "  same, 3D scene hidden + pushes at 0.5 Hz (browser not busy rendering in software):",
            f"    slider -> controller latency    : median {self.quiet_latency_median_ms:.1f} ms, "
            f"max {self.quiet_latency_max_ms:.1f} ms",
            f"    all [ms]: {', '.join(f'{v:.1f}' for v in self.quiet_latencies_ms)}",
        ])


def _window(dash, seconds: float) -> dict:
    runner = dash.runner
    c0, r0, d0 = time.process_time(), runner.cpu_s, dash.display_cpu_s
    p0, s0 = dash.plots.pushes, dash.scene_pushes
    t0, w0 = runner.snapshot.t, time.perf_counter()
    time.sleep(seconds)
    w = time.perf_counter() - w0
    return dict(
        rtf=(runner.snapshot.t - t0) / w,
        cpu_total=(time.process_time() - c0) / w,
        cpu_sim=(runner.cpu_s - r0) / w,
        cpu_display=(dash.display_cpu_s - d0) / w,
        plot_hz=(dash.plots.pushes - p0) / w,
        scene_hz=(dash.scene_pushes - s0) / w,
        compute_rtf=runner.stats.compute_rtf,
    )


def slider_latencies(page, runner, label: str, gain: str, presses: int) -> list[tuple]:
    """Press ArrowRight/ArrowLeft alternately on the log slider ``label``; for each press
    (total, browser part, server part) [s]: key press -> controller first stepped with the
    new ``gain``; key press -> command enqueued by the GUI callback (browser, websocket,
    viser); enqueued -> first step (runner)."""
    from .browser import row

    thumb = row(page, label).locator("[role=slider]")
    thumb.focus()
    out = []
    for i in range(presses):
        last_seq = max((r.seq for r in runner.command_records()), default=0)
        t0 = time.perf_counter()
        thumb.press("ArrowRight" if i % 2 == 0 else "ArrowLeft")
        rec = None
        deadline = t0 + 5.0
        while time.perf_counter() < deadline:
            recs = [r for r in runner.command_records()
                    if r.seq > last_seq and isinstance(r.command, SetGain) and r.command.name == gain]
            if recs and recs[0].t_first_step is not None:
                rec = recs[0]
                break
            time.sleep(0.0005)
        if rec is not None:
            out.append((rec.t_first_step - t0, rec.t_enqueued - t0, rec.t_first_step - rec.t_enqueued))
        time.sleep(0.25)  # > the browser's 50 ms message throttle
    return out


def measure(preset: str = "two_link", seconds: float = 5.0, presses: int = 15,
            width: int = 1600, height: int = 900, gl: str = "swiftshader") -> Measurement:
    from .app import Dashboard
    from .browser import chromium, open_dashboard, webgl_renderer

    dash = Dashboard(preset, port=0, verbose=False)
    try:
        with chromium(gl=gl) as browser:
            page = open_dashboard(browser, dash.url, width=width, height=height)
            renderer = webgl_renderer(page)
            time.sleep(1.0)
            at1 = _window(dash, seconds)
            lats = slider_latencies(page, dash.runner, "log₁₀ α₁", "alpha1", presses)
            # Software WebGL spends most of the page's main thread rendering frames (every
            # GUI change redraws the 3D view); measure the GUI path once more with the 3D
            # scene hidden and the pushes slowed, as a stand-in for a GPU-equipped browser.
            rates = dash.scene_rl.rate_hz, dash.plot_rl.rate_hz
            dash.scene_rl.rate_hz = dash.plot_rl.rate_hz = 0.5
            hidden = [dash.scene._root] + dash.scene_nodes
            for h in hidden:
                h.visible = False
            time.sleep(2.0)
            quiet = slider_latencies(page, dash.runner, "log₁₀ α₁", "alpha1", presses)
            for h in hidden:
                h.visible = True
            dash.scene_rl.rate_hz, dash.plot_rl.rate_hz = rates
            dash.runner.set_speed(AS_FAST_AS_POSSIBLE)
            time.sleep(1.0)
            fast = _window(dash, seconds)
            dash.runner.set_speed(1.0)
    finally:
        dash.stop()
    lat_ms = [1e3 * v[0] for v in lats]
    br_ms = [1e3 * v[1] for v in lats]
    sv_ms = [1e3 * v[2] for v in lats]
    med = lambda x: statistics.median(x) if x else math.nan  # noqa: E731
    return Measurement(
        preset=str(preset), gl=gl, webgl_renderer=renderer, seconds=seconds, rtf_1x=at1["rtf"], headroom_rtf=fast["rtf"],
        compute_rtf_1x=at1["compute_rtf"], cpu_total=at1["cpu_total"], cpu_sim=at1["cpu_sim"],
        cpu_display=at1["cpu_display"],
        cpu_other=max(0.0, at1["cpu_total"] - at1["cpu_sim"] - at1["cpu_display"]),
        plot_push_hz=at1["plot_hz"], scene_push_hz=at1["scene_hz"],
        latency_median_ms=med(lat_ms), latency_max_ms=max(lat_ms) if lat_ms else math.nan,
        latency_browser_median_ms=med(br_ms), latency_server_median_ms=med(sv_ms),
        latency_server_max_ms=max(sv_ms) if sv_ms else math.nan, latencies_ms=lat_ms,
        quiet_latency_median_ms=med([1e3 * v[0] for v in quiet]),
        quiet_latency_max_ms=max([1e3 * v[0] for v in quiet]) if quiet else math.nan,
        quiet_latencies_ms=[1e3 * v[0] for v in quiet])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tendonlab.dashboard.measure", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="two_link")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each measuring window [s]")
    ap.add_argument("--presses", type=int, default=15, help="slider presses for the latency")
    ap.add_argument("--gl", choices=("swiftshader", "llvmpipe", "both"), default="both",
                    help="how the headless browser renders WebGL (default: both, one after the other)")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = ap.parse_args(argv)
    modes = ("swiftshader", "llvmpipe") if args.gl == "both" else (args.gl,)
    results = [measure(args.preset, args.seconds, args.presses, gl=g) for g in modes]
    if args.json:
        import json

        print(json.dumps([asdict(m) for m in results], indent=2))
    else:
        print("\n\n".join(m.report() for m in results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
