"""Command line: ``tendonlab run | bench | serve | presets``.

Exit codes: 0 success, 1 the simulation diverged (the data up to the divergence is still
written), 2 bad input (a preset, an override, a CSV, an argument), 130 interrupted (Ctrl-C
during a closed-loop run still writes the data so far).
Every user error is one line ``tendonlab: error: <message>`` on stderr, no traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from pathlib import Path

from . import __version__
from .errors import DivergenceError, TendonlabError

PROG = "tendonlab"
EXIT_OK, EXIT_DIVERGED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(TendonlabError):
    """A bad command-line argument that argparse cannot check (exit 2)."""


# ---------------------------------------------------------------------------------------------
# argument parsing
# ---------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG, description="Adaptive partial-state-feedback control of tendon-driven arms: "
        "headless runs, benchmarks and the browser dashboard.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("run", help="run a preset headless (closed loop, or an open-loop torque replay)",
                       description="Run a preset headless and print a summary. PRESET is a preset "
                       "name (see `tendonlab presets`) or a path to a TOML file.")
    r.add_argument("preset", metavar="PRESET")
    r.add_argument("--duration", "-T", type=float, metavar="T",
                   help="simulated time [s] (default: the preset's duration; with --torque-csv "
                   "the last row's t)")
    r.add_argument("--set", "-s", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a preset key, value in TOML syntax (repeatable), "
                   "e.g. --set gains.Ks=20 --set trajectory.omega=[1.0,2.0]")
    r.add_argument("--out", "-o", type=Path, metavar="FILE.npz", help="save every logged array as NPZ")
    r.add_argument("--csv", type=Path, metavar="FILE.csv", help="save the time series as CSV")
    r.add_argument("--plot", type=Path, metavar="FILE.png", help="save a summary plot (PNG)")
    r.add_argument("--torque-csv", type=Path, metavar="FILE",
                   help="replay actuator torques open loop, without the controller: CSV with a "
                   "header row t,tau_1..tau_m; zero-order hold; the first t must be <= 0")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress bar and no summary")
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="measure closed-loop and plant-only speed",
                       description="Steps per second and real-time factor of the closed loop and "
                       "of the plant alone, per preset (default: all shipped presets).")
    b.add_argument("presets", nargs="*", metavar="PRESET")
    b.add_argument("--seconds", type=float, default=2.0, metavar="S",
                   help="wall time per measurement [s] (default 2)")
    b.set_defaults(func=cmd_bench)

    s = sub.add_parser("serve", help="start the browser dashboard",
                       description="Start the viser dashboard and print its URL (Ctrl-C stops).")
    s.add_argument("preset", nargs="?", default="two_link", metavar="PRESET",
                   help="preset name or TOML path (default: two_link)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; anything else is reachable "
                   "from other machines)")
    s.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    s.add_argument("--open", action="store_true", help="open the dashboard in a web browser")
    s.set_defaults(func=cmd_serve)

    p = sub.add_parser("presets", help="list the shipped presets")
    p.set_defaults(func=cmd_presets)
    return ap


def parse_overrides(items) -> dict:
    """``["gains.k=2", ...]`` -> ``{"gains.k": "2"}`` (values are parsed as TOML by load_preset)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. --set gains.Ks=20")
        if not value.strip():
            raise UsageError(f"--set {item!r}: key {key} has no value (expected KEY=VALUE)")
        out[key] = value.strip()
    return out


def _check_output(option: str, path: Path | None) -> None:
    if path is None:
        return
    parent = path.expanduser().resolve().parent
    if not parent.is_dir():
        raise UsageError(f"{option} {str(path)!r}: directory {str(parent)!r} does not exist")
    if path.is_dir():
        raise UsageError(f"{option} {str(path)!r}: is a directory")


def _console(stderr: bool = False):
    from rich.console import Console
    con = Console(stderr=stderr, highlight=False, soft_wrap=False)
    if not con.is_terminal and "COLUMNS" not in os.environ:
        con.width = 120              # logs and pipes: do not squeeze the tables into 80 columns
    return con


# ---------------------------------------------------------------------------------------------
# run
# ---------------------------------------------------------------------------------------------

class _Progress:
    """A rich progress bar on stderr (or nothing with quiet=True)."""

    def __init__(self, total: float, label: str, quiet: bool):
        self.total = total
        self.p = None
        if quiet:
            return
        from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)
        self.p = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                          TextColumn("t = {task.completed:.2f} / {task.total:.2f} s"),
                          TextColumn("{task.fields[rtf]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                          console=_console(stderr=True), transient=False)
        self.task = self.p.add_task(label, total=total, rtf="")
        self.first = None            # (t, wall) of the first report: excludes model build / compile
        self.p.start()

    def __call__(self, t: float, total: float | None = None) -> None:
        if self.p is not None:
            now = time.perf_counter()
            if self.first is None:
                self.first = (t, now)
            dt, dw = t - self.first[0], now - self.first[1]
            rtf = f"{dt / dw:.3g}× real time" if dw > 0 else ""
            self.p.update(self.task, completed=min(t, self.total), rtf=rtf)

    def close(self) -> None:
        if self.p is not None:
            self.p.stop()


def _run_closed_loop(preset, duration: float, progress) -> tuple:
    """Drive a Simulation for ``duration``; returns (result, sim, error or None, interrupted)."""
    from .sim.simulation import Simulation
    sim = Simulation(preset)
    total = int(round(duration / sim.dt))
    block = max(1, int(round(0.05 / sim.dt)))
    err, interrupted = None, False
    t0 = time.perf_counter()
    try:
        while sim.step < total:
            sim.advance(min(block, total - sim.step))
            progress(sim.t, duration)
    except DivergenceError as exc:
        err = exc
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    if err is None:
        sim.finish()          # log the final state too (as simulate() does)
    res = sim.history()
    res.wall_time = wall
    if err is not None:
        res.status = str(err)
    elif interrupted:
        res.status = f"interrupted at t = {sim.t:.6g} s"
    return res, sim, (str(err) if err is not None else None), interrupted


def _run_replay(preset, t_rows, tau_rows, source: Path, duration, progress) -> tuple:
    """Open-loop torque replay; returns (result, None, divergence message or None, False)."""
    from .sim.openloop import replay_torques
    res = replay_torques(preset, t_rows, tau_rows, duration, progress=progress,
                         raise_on_divergence=False, source=str(source))
    return res, None, (res.status if res.status != "ok" else None), False


def _save_outputs(res, args, out) -> None:
    for option, path, write in (("--out", args.out, lambda p: res.save(p)),
                                ("--csv", args.csv, lambda p: res.to_csv(p)),
                                ("--plot", args.plot, lambda p: _plot(res, p))):
        if path is None:
            continue
        try:
            write(path)
        except OSError as exc:
            raise UsageError(f"{option} {str(path)!r}: cannot write: {exc.strerror or exc}") from None
        if out is not None:
            out.print(f"wrote {_esc(str(path))}")


def _plot(res, path):
    from .plot import plot_result
    return plot_result(res, path)


def cmd_run(args) -> int:
    from .presets import load_preset
    overrides = parse_overrides(args.overrides)
    for option in ("out", "csv", "plot"):
        _check_output(f"--{option}", getattr(args, option))
    preset = load_preset(args.preset, **overrides)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration {args.duration!r}: must be a positive number of seconds")
    replaying = args.torque_csv is not None
    if replaying:
        from .sim.openloop import read_torque_csv
        t_rows, tau_rows = read_torque_csv(args.torque_csv, preset.m)   # validate before building
        duration = args.duration if args.duration is not None else float(t_rows[-1])
        if not duration > 0:
            raise UsageError(f"--torque-csv {str(args.torque_csv)!r}: the last row's t = {t_rows[-1]!r} "
                             "is not > 0; give --duration")
    else:
        duration = float(args.duration if args.duration is not None else preset.duration)
    label = ("replay " if replaying else "run ") + preset.file.stem
    bar = _Progress(duration, label, args.quiet)
    try:
        if replaying:
            res, sim, err, interrupted = _run_replay(preset, t_rows, tau_rows, args.torque_csv,
                                                     duration, bar)
        else:
            res, sim, err, interrupted = _run_closed_loop(preset, duration, bar)
    finally:
        bar.close()
    out = None if args.quiet else _console()
    if out is not None:
        if replaying:
            print_replay_summary(out, preset, res, duration)
        else:
            print_summary(out, preset, res, sim, duration)
    _save_outputs(res, args, out)
    if interrupted:
        print(f"{PROG}: interrupted at t = {res.duration:.6g} s (data up to there saved)", file=sys.stderr)
        return EXIT_INTERRUPTED
    if err is not None:
        print(f"{PROG}: {_one_line(err)}", file=sys.stderr)
        return EXIT_DIVERGED
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# summaries
# ---------------------------------------------------------------------------------------------

def _g(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.3g}"


def _rel_err(hat, true):
    import numpy as np
    den = float(np.linalg.norm(true))
    if not len(hat) or den == 0:
        return math.nan, math.nan
    return (float(np.linalg.norm(true - hat[0])) / den, float(np.linalg.norm(true - hat[-1])) / den)


def error_stats(res, tail: float = 2.0) -> list[dict]:
    """Per joint: RMS and max |e| over the run and over its last ``tail`` seconds."""
    import numpy as np
    t, e = res["t"], res["e"]
    late = t >= (t[-1] - tail) if len(t) else np.zeros(0, bool)
    rows = []
    for j in range(e.shape[1]):
        ej = np.abs(e[:, j])
        el = ej[late]
        rows.append(dict(rms=float(np.sqrt(np.mean(ej ** 2))) if len(ej) else math.nan,
                         max=float(ej.max()) if len(ej) else math.nan,
                         rms_tail=float(np.sqrt(np.mean(el ** 2))) if len(el) else math.nan,
                         max_tail=float(el.max()) if len(el) else math.nan))
    return rows


def _verdict(holds) -> str:
    return {True: "[green]✓[/]", False: "[red]✗[/]", None: "[yellow]cannot be certified[/]"}[holds]


def print_summary(out, preset, res, sim, duration: float) -> None:
    from rich.table import Table
    from rich.markup import escape
    T = res.duration
    tail = min(2.0, T)
    out.print(f"[bold]{escape(preset.name)}[/]  ({escape(str(preset.file))})")
    et = Table(title=_esc(f"tracking error |e| = |q_d − q| [rad]  (last {tail:.3g} s: t ≥ {T - tail:.3g} s)"),
               title_justify="left")
    for c in ("joint", "RMS", "max", f"RMS last {tail:.3g} s", f"max last {tail:.3g} s"):
        et.add_column(_esc(c), justify="left" if c == "joint" else "right")
    for name, st in zip(preset.joints, error_stats(res, 2.0)):
        et.add_row(escape(name), _g(st["rms"]), _g(st["max"]), _g(st["rms_tail"]), _g(st["max_tail"]))
    out.print(et)

    pt = Table(title=_esc("parameter estimates: relative error ‖φ − φ̂‖/‖φ‖"), title_justify="left")
    for c in ("parameters", "initial", "final"):
        pt.add_column(_esc(c), justify="left" if c == "parameters" else "right")
    for key, lab in (("phi_r", "φ_r (link, (21))"), ("phi_1", "φ1 = [J; B] (44)"),
                     ("phi_2", "φ2 = [1/J; B/J] (50)")):
        a, b = _rel_err(res[key + "_hat"], res[key])
        pt.add_row(lab, _g(a), _g(b))
    frozen = sim.adaptation.get("frozen") if sim is not None else False
    if frozen:
        pt.caption = "adaptation frozen"
    out.print(pt)

    f = res["tension"]
    tt = Table(title=_esc("tendon tensions f_t [N]"), title_justify="left")
    for c in ("tendon", "min", "max", "final"):
        tt.add_column(_esc(c), justify="left" if c == "tendon" else "right")
    for i, tn in enumerate(preset.tendons):
        if len(f):
            tt.add_row(escape(tn.name), _g(f[:, i].min()), _g(f[:, i].max()), _g(f[-1, i]))
    if len(f) and f.min() <= 0:
        tt.caption = ("[yellow]a tension reached ≤ 0 N: a slack tendon (pull-only) or a pushing one "
                      "(linear law) -- either way outside the theorem[/]")
    out.print(tt)

    if sim is not None:
        gt = Table(title=_esc("gain conditions (derivation §8.2)"), title_justify="left", show_lines=False)
        for c in ("verdict", "condition", "detail"):
            gt.add_column(c)
        try:
            conds = sim.gain_conditions()
        except Exception as exc:          # pragma: no cover - diagnostics must not kill a finished run
            conds = []
            out.print(f"[yellow]gain conditions unavailable: {escape(str(exc))}[/]")
        for c in conds:
            gt.add_row(_verdict(c.holds), escape(f"{c.name}: {c.text}"), escape(c.detail))
        out.print(gt)
    _print_timing(out, res, T, duration)


def _print_timing(out, res, T: float, duration: float) -> None:
    wall = res.wall_time
    rtf = T / wall if wall and wall > 0 else math.nan
    status = res.status if res.status != "ok" else "ok"
    out.print(f"simulated {T:.4g} s of {duration:.4g} s in {wall:.3g} s wall time: "
              f"[bold]{rtf:.3g}× real time[/]   status: {_esc(status.split(';')[0])}")


def print_replay_summary(out, preset, res, duration: float) -> None:
    from rich.table import Table
    from rich.markup import escape
    import numpy as np
    T = res.duration
    out.print(f"[bold]{escape(preset.name)}[/] — open-loop torque replay (no controller)")
    q, qd = res["q"], res["qdot"]
    jt = Table(title=_esc("links"), title_justify="left")
    for c in ("joint", "q(0) [rad]", "q(T) [rad]", "min q", "max q", "max |q̇| [rad/s]"):
        jt.add_column(_esc(c), justify="left" if c == "joint" else "right")
    for j, name in enumerate(preset.joints):
        jt.add_row(escape(name), _g(q[0, j]), _g(q[-1, j]), _g(q[:, j].min()), _g(q[:, j].max()),
                   _g(np.abs(qd[:, j]).max()))
    out.print(jt)
    f = res["tension"]
    tt = Table(title=_esc("tendon tensions f_t [N]"), title_justify="left")
    for c in ("tendon", "initial", "min", "max", "final"):
        tt.add_column(_esc(c), justify="left" if c == "tendon" else "right")
    for i, tn in enumerate(preset.tendons):
        tt.add_row(escape(tn.name), _g(f[0, i]), _g(f[:, i].min()), _g(f[:, i].max()), _g(f[-1, i]))
    out.print(tt)
    _print_timing(out, res, T, duration)


# ---------------------------------------------------------------------------------------------
# bench, serve, presets
# ---------------------------------------------------------------------------------------------

def cmd_bench(args) -> int:
    from rich.table import Table
    from .bench import COLUMNS, run_bench
    from .presets import load_preset
    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise UsageError(f"--seconds {args.seconds!r}: must be a positive number of seconds")
    presets = [load_preset(p) for p in args.presets] or None      # validate all first
    err = _console(stderr=True)
    rows = run_bench(presets, args.seconds,
                     progress=lambda i, k, name: err.print(f"bench {i + 1}/{k}: {name} …"))
    out = _console()
    tab = Table(title=_esc(f"tendonlab bench ({args.seconds:g} s wall per measurement)"), title_justify="left")
    for key, head in COLUMNS:
        tab.add_column(_esc(head), justify="left" if key == "preset" else "right")
    for r in rows:
        tab.add_row(r["preset"], f"{r['dt']:.3g}", f"{r['closed_steps_per_s']:,.0f}", f"{r['closed_rtf']:.3g}",
                    f"{r['plant_steps_per_s']:,.0f}", f"{r['plant_rtf']:.3g}", f"{r['cost_ratio']:.3g}")
    out.print(tab)
    notes = [f"{r['preset']}: the run diverged {r['closed_restarts']} (closed loop) / {r['plant_restarts']} "
             "(plant only) times and was reset" for r in rows if r["closed_restarts"] or r["plant_restarts"]]
    for n in notes:
        out.print(f"[yellow]{n}[/]")
    return EXIT_OK


def cmd_serve(args) -> int:
    from .presets import load_preset
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: must be in 0..65535")
    preset = load_preset(args.preset)
    from .dashboard import serve       # imported late: viser is slow to import
    print(f"tendonlab: building {preset.name!r} (the first start on a machine compiles the "
          "closed-loop kernels for this arm size, about 20-30 s; later starts take seconds) …", file=sys.stderr, flush=True)
    # Dashboard itself warns on stderr when the host is not a loopback address.
    try:
        serve(preset, host=args.host, port=args.port, open_browser=args.open)
    except OSError as exc:
        raise UsageError(f"--host {args.host} --port {args.port}: cannot listen: "
                         f"{exc.strerror or exc}") from None
    return EXIT_OK


def cmd_presets(args) -> int:
    from rich.table import Table
    from rich.markup import escape
    from .presets import list_presets, load_preset
    tab = Table(title=_esc("presets (tendonlab run NAME / tendonlab serve NAME)"), title_justify="left")
    for c in ("name", "n", "m", "dt [s]", "description"):
        tab.add_column(_esc(c), justify="right" if c in ("n", "m", "dt [s]") else "left")
    for path in list_presets():
        try:
            p = load_preset(path)
            tab.add_row(path.stem, str(p.n), str(p.m), f"{p.dt:g}", escape(p.name))
        except TendonlabError as exc:
            tab.add_row(path.stem, "", "", "", f"[red]{escape(_one_line(str(exc)))}[/]")
    _console().print(tab)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------

def _esc(text: str) -> str:
    """Escape rich markup (headings like "f_t [N]" would otherwise lose their "[N]")."""
    from rich.markup import escape
    return escape(text)


def _one_line(msg: str) -> str:
    return " ".join(msg.split())


def main(argv=None) -> int:
    """Entry point of the ``tendonlab`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:          # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_INPUT
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = _show_warning
        return _dispatch(args)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings (dt too large for the fast mode, pull-only tendons, ...) as one clean line."""
    print(f"{PROG}: warning: {_one_line(str(message))}", file=sys.stderr)


def _dispatch(args) -> int:
    try:
        return args.func(args)
    except DivergenceError as exc:
        print(f"{PROG}: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_DIVERGED
    except TendonlabError as exc:
        print(f"{PROG}: error: {_one_line(str(exc))}", file=sys.stderr)
        return getattr(exc, "exit_code", EXIT_INPUT)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":          # pragma: no cover
    raise SystemExit(main())
