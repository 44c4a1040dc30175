"""Background-thread runner around a :class:`~tendonlab.sim.simulation.Simulation`.

The runner owns all mutable simulation state. Everything else (the dashboard, a CLI
loop, tests) talks to it in two ways only:

* **commands** -- small value objects (:class:`SetGain`, :class:`Pause`, :class:`Reset`,
  :class:`Rebuild`, ...) put on a thread-safe :class:`queue.Queue` with
  :meth:`Runner.submit`. The runner thread drains the queue only *between*
  ``sim.advance()`` blocks, so a step never sees half a change (mjlab's ``request_*``
  pattern, mujoco viewer's "UI requests are flags read between steps").
* **read-only publications** -- the latest :class:`Snapshot` (``Runner.snapshot``), a
  :class:`RunnerState` (play/pause, speed, gains, gain conditions, divergence, ...), a
  bounded rolling :class:`SampleBuffer` of logged samples for plots
  (``Runner.samples(...)``) and :class:`RunnerStats` (achieved real-time factor,
  compute headroom).

Pacing: the simulation runs in blocks of about ``block_wall_s`` (5-10 ms) of wall
time. With pacing on, the runner keeps simulated time at ``speed`` x wall-clock time
since an anchor; if it falls more than ``resync_s`` (0.1 s) behind it re-anchors to the
wall clock instead of racing to catch up (mujoco viewer). ``speed = math.inf`` runs as
fast as possible; the achieved real-time factor is then the headroom.

Divergence: a :class:`~tendonlab.errors.DivergenceError` from ``advance`` pauses the
run, records the message (``RunnerState.divergence``, listeners get a
:class:`RunnerEvent` of kind ``"diverged"``) and the runner keeps serving; a
:class:`Reset` recovers.

Rebuilding a Simulation (new preset, mismatch, payload or trajectory) happens in the
runner thread, between blocks. A failure to build keeps the old simulation and is
reported as an ``"error"`` event.

Latency bookkeeping: every command gets an enqueue time, an apply time and the start
time of the first ``advance`` block that ran with it ("the controller first stepped
with it"), all on ``time.perf_counter()``; see :meth:`Runner.command_records`.

This module does not import viser (imports go one way: sim -> dashboard).
"""
from __future__ import annotations

import collections
import math
import queue
import threading
import time
import traceback
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from tendonlab.errors import DivergenceError

AS_FAST_AS_POSSIBLE = math.inf
"""Speed value meaning "no pacing, run as fast as the machine allows"."""
SPEED_MIN = 0.1
SPEED_MAX = 10.0


# --------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class Command:
    """Base class of runner commands (value objects; bookkeeping lives in the envelope)."""

    @property
    def kind(self) -> str:
        return type(self).__name__


@dataclass(frozen=True)
class SetGain(Command):
    """``sim.set_gain(name, value)``: takes effect at the next block, no reset."""

    name: str
    value: float


@dataclass(frozen=True)
class SetAdaptation(Command):
    """``sim.set_adaptation(name, value)`` for ``Gamma``, ``Gamma1``, ``Gamma2``."""

    name: str
    value: float


@dataclass(frozen=True)
class SetFrozen(Command):
    """Freeze (``True``) or unfreeze all adaptation laws."""

    frozen: bool


@dataclass(frozen=True)
class Play(Command):
    """Run continuously (refused while diverged: reset first)."""


@dataclass(frozen=True)
class Pause(Command):
    """Stop advancing; the runner keeps applying commands."""


@dataclass(frozen=True)
class Step(Command):
    """Pause, then advance ``n_steps`` RK4 steps (default: ``Runner.step_duration`` of
    simulated time)."""

    n_steps: int | None = None


@dataclass(frozen=True)
class Reset(Command):
    """``sim.reset()``: back to the preset's initial state, t = 0; clears the plot buffer."""


@dataclass(frozen=True)
class SetSpeed(Command):
    """Real-time factor target in [0.1, 10], or ``math.inf`` for as fast as possible."""

    speed: float


@dataclass(frozen=True)
class Rebuild(Command):
    """Build a new Simulation (preset, mismatch, payload or trajectory changed).

    ``preset=None`` starts from the current settings (``sim.current_preset()``, i.e. the
    gains and adaptation rates set so far are kept); ``overrides`` are dotted preset keys
    applied with ``Preset.replace`` (e.g. ``{"mismatch.payload_mass": 0.2}``).
    """

    preset: Any = None
    overrides: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LoadPreset(Rebuild):
    """Rebuild from another preset (a Preset, a preset name or a path), with its own gains."""


@dataclass(frozen=True)
class Call(Command):
    """Run ``fn(sim)`` in the runner thread between blocks; the ticket's future gets the
    result. For reads that must not race the integrator (``sim.history()``, ...)."""

    fn: Callable[[Any], Any] = field(compare=False, default=lambda sim: None)


@dataclass(frozen=True)
class _Stop(Command):
    pass


_CONTROLLER_COMMANDS = (SetGain, SetAdaptation, SetFrozen)


@dataclass
class CommandRecord:
    """Bookkeeping of one submitted command (times from ``time.perf_counter()`` [s])."""

    seq: int
    command: Command
    t_enqueued: float
    t_applied: float | None = None
    t_first_step: float | None = None  # start of the first advance() block run with it
    sim_t_applied: float | None = None  # simulated time when applied [s]
    error: str | None = None

    @property
    def latency(self) -> float | None:
        """Enqueue -> first controller step [s] (None if it has not stepped yet)."""
        if self.t_first_step is None:
            return None
        return self.t_first_step - self.t_enqueued


@dataclass
class Ticket:
    """Returned by :meth:`Runner.submit`: the command's record and a future that is
    done once the command was applied (result of :class:`Call`, else None)."""

    record: CommandRecord
    future: Future

    def wait(self, timeout: float | None = 10.0) -> Any:
        return self.future.result(timeout)


@dataclass(frozen=True)
class RunnerEvent:
    """Pushed to listeners (called in the runner thread -- keep them short)."""

    kind: str  # "diverged" | "reset" | "rebuilt" | "error" | "state"
    message: str
    sim_t: float
    wall_t: float  # time.time()


@dataclass(frozen=True)
class RunnerState:
    """Read-only picture of what the runner is doing (replaced, never mutated)."""

    running: bool
    speed: float  # target real-time factor (math.inf: as fast as possible)
    sim_t: float  # simulated time at the last state change [s] (snapshot.t is live)
    gains: Mapping[str, float]
    adaptation: Mapping[str, float]
    frozen: bool
    conditions: tuple  # sim.gain_conditions(), recomputed after each change
    preset: Any  # the preset the current Simulation was built from
    diverged: bool
    divergence: str | None  # message of the last DivergenceError, None if none
    error: str | None  # message of the last failed command (e.g. rebuild), else None
    generation: int  # incremented at every reset / rebuild (plots restart)
    version: int  # incremented at every state change (GUI sync)


@dataclass(frozen=True)
class RunnerStats:
    rtf: float  # achieved real-time factor over the last ~1 s of running (nan: n/a)
    compute_rtf: float  # simulated seconds per wall second spent inside advance() (headroom)
    blocks: int
    steps: int
    resyncs: int  # times the pacing fell > resync_s behind and re-anchored
    last_block_steps: int
    last_block_wall: float  # [s]


# ----------------------------------------------------------------------- sample buffer
class SampleBuffer:
    """Bounded ring buffer of logged samples (rows in time order), thread-safe.

    ``extend`` appends the dict returned by ``sim.drain_samples()`` (every key an array
    whose first axis is time); memory is fixed at ``capacity`` rows per key.
    """

    def __init__(self, capacity: int = 16384):
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._arrays: dict[str, np.ndarray] = {}
        self._count = 0  # rows ever written since clear()

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    @property
    def total_rows(self) -> int:
        return self._count

    def clear(self) -> None:
        with self._lock:
            self._arrays = {}
            self._count = 0

    def extend(self, samples: Mapping[str, np.ndarray]) -> None:
        if not samples:
            return
        t = np.asarray(samples.get("t", ()))
        k = int(t.shape[0]) if t.ndim else 0
        if k == 0:
            return
        with self._lock:
            if not self._arrays:
                for key, val in samples.items():
                    val = np.asarray(val)
                    self._arrays[key] = np.full((self.capacity, *val.shape[1:]), np.nan, dtype=np.float64)
            cap = self.capacity
            src0 = 0
            if k > cap:  # only the last `cap` rows survive
                src0 = k - cap
            start = (self._count + src0) % cap
            idx = (start + np.arange(k - src0)) % cap
            for key, arr in self._arrays.items():
                val = samples.get(key)
                if val is None:
                    continue
                val = np.asarray(val, dtype=np.float64)
                if val.shape[1:] != arr.shape[1:]:
                    continue
                arr[idx] = val[src0:]
            self._count += k

    def last(self, keys: Iterable[str] | None = None) -> dict[str, np.ndarray] | None:
        """Copies of the newest row (None if empty): a cheap live pose for the 3D view."""
        with self._lock:
            if self._count == 0 or "t" not in self._arrays:
                return None
            i = (self._count - 1) % self.capacity
            names = self._arrays.keys() if keys is None else [k for k in keys if k in self._arrays]
            return {k: self._arrays[k][i].copy() for k in names}

    def window(
        self,
        seconds: float | None = None,
        max_points: int | None = None,
        keys: Iterable[str] | None = None,
    ) -> dict[str, np.ndarray]:
        """Copies of the rows of the last ``seconds`` of simulated time, decimated to at
        most ``max_points`` rows (stride aligned to the absolute row index so the plot
        does not flicker while the window slides; the newest row is always included)."""
        with self._lock:
            n = min(self._count, self.capacity)
            if n == 0 or "t" not in self._arrays:
                return {}
            first_abs = self._count - n
            abs_rows = np.arange(first_abs, self._count)
            idx = abs_rows % self.capacity
            t = self._arrays["t"][idx]
            if seconds is not None:
                cut = int(np.searchsorted(t, t[-1] - seconds, side="left"))
                abs_rows, idx = abs_rows[cut:], idx[cut:]
            if max_points is not None and len(idx) > max_points:
                stride = int(math.ceil(len(idx) / max(1, max_points - 1)))
                keep = (abs_rows % stride) == 0
                keep[-1] = True
                idx = idx[keep]
            names = self._arrays.keys() if keys is None else [k for k in keys if k in self._arrays]
            return {k: self._arrays[k][idx].copy() for k in names}


# ----------------------------------------------------------------------------- runner
@dataclass
class _Envelope:
    command: Command
    record: CommandRecord
    future: Future


# Logged rows a live Simulation keeps for "export current run" (1 ms apart: the last 60 s,
# about 60 MB); older rows are dropped so memory stays bounded however long it runs.
HISTORY_ROWS = 60_000
"""Logged rows a Simulation built by the runner retains (~20 s at 1 ms): bounded memory
for a server that runs for hours; it is also what "export the current run" exports."""


def _default_sim_factory(preset):
    from tendonlab.sim.simulation import Simulation  # lazy: heavy import, numba

    return Simulation(preset, max_log_rows=HISTORY_ROWS)


def _initial_frozen(sim, default: bool) -> bool:
    """Whether adaptation is frozen in a freshly built/reset Simulation."""
    for get in (
        lambda: sim.frozen,
        lambda: dict(sim.adaptation)["frozen"],
        lambda: sim.preset.adaptation.frozen,
    ):
        try:
            return bool(get())
        except Exception:
            continue
    return default


def _resolve_preset(p):
    if isinstance(p, (str, Path)):
        from tendonlab.presets import load_preset

        return load_preset(p)
    return p


class Runner:
    """Owns a Simulation and advances it in a background thread.

    Args:
        source: a Preset, a preset name/path, or an already built Simulation.
        sim_factory: ``sim_factory(preset) -> Simulation`` used for the first build (if
            ``source`` is a preset) and for every :class:`Rebuild`. Default: ``Simulation``.
        pacing: real-time pacing (``False`` for tests: every block runs back to back).
        speed: initial target real-time factor (``math.inf``: as fast as possible).
        playing: start running as soon as :meth:`start` is called.
        block_wall_s: wall time per advance() block [s] (5-10 ms).
        block_steps: fixed number of RK4 steps per block (overrides the adaptive size;
            handy for deterministic tests).
        step_duration: simulated time advanced by a :class:`Step` without n_steps [s].
        resync_s: re-anchor pacing when this far behind the wall clock [s].
        snapshot_interval_s: publish ``sim.snapshot()`` at most this often while running
            [s] (a snapshot evaluates diagnostics such as V, ~5 ms; the 3D view poses from
            the newest logged sample instead, ``buffer.last()``). It is always refreshed
            after a pause, step, reset, rebuild or divergence.
        drain_interval_s: move new logged samples into the plot buffer at most this often
            while running [s] (``sim.drain_samples()`` costs a few ms; the plots need
            ~12 Hz, the 3D view ~30 Hz).
        buffer_rows: capacity of the rolling sample buffer (rows of ~1 ms sim time).
        record_maxlen: how many :class:`CommandRecord` are kept.
    """

    def __init__(
        self,
        source,
        *,
        sim_factory: Callable[[Any], Any] | None = None,
        pacing: bool = True,
        speed: float = 1.0,
        playing: bool = True,
        block_wall_s: float = 0.008,
        block_steps: int | None = None,
        step_duration: float = 0.02,
        resync_s: float = 0.1,
        snapshot_interval_s: float = 0.1,
        drain_interval_s: float = 1.0 / 30.0,
        buffer_rows: int = 16384,
        record_maxlen: int = 1000,
    ):
        self._factory = sim_factory or _default_sim_factory
        if hasattr(source, "advance") and hasattr(source, "snapshot"):
            self._sim = source
        else:
            self._sim = self._factory(_resolve_preset(source))
        self.pacing = bool(pacing)
        self.block_wall_s = float(block_wall_s)
        self.block_steps = None if block_steps is None else max(1, int(block_steps))
        self.step_duration = float(step_duration)
        self.resync_s = float(resync_s)
        self.snapshot_interval_s = float(snapshot_interval_s)
        self.drain_interval_s = float(drain_interval_s)
        self._last_drain_wall = -math.inf
        self._last_snapshot_wall = -math.inf

        self._queue: queue.Queue[_Envelope] = queue.Queue()
        self._seq = 0
        self._seq_lock = threading.Lock()
        self._records: collections.deque[CommandRecord] = collections.deque(maxlen=record_maxlen)
        self._records_lock = threading.Lock()
        self._awaiting_step: list[CommandRecord] = []
        self._listeners: list[Callable[[RunnerEvent], None]] = []
        self.buffer = SampleBuffer(buffer_rows)

        self._thread: threading.Thread | None = None
        self._stop_flag = False
        self.cpu_s = 0.0

        # Runner-thread-only state.
        self._running = bool(playing)
        self._speed = self._check_speed(speed)
        self._diverged = False
        self._divergence: str | None = None
        self._error: str | None = None
        self._generation = 0
        self._version = 0
        self._conditions: tuple = ()
        self._conditions_dirty = False
        self._frozen = _initial_frozen(self._sim, False)
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = float(self._sim.t)
        self._steps_per_s: float | None = None  # measured compute throughput [steps / wall s]
        self._rtf_hist: collections.deque = collections.deque(maxlen=512)  # (wall, sim_t)
        self._compute_hist: collections.deque = collections.deque(maxlen=512)  # (wall, dwall, dsim)
        self._blocks = 0
        self._steps = 0
        self._resyncs = 0
        self._last_block_steps = 0
        self._last_block_wall = 0.0

        # Published (replaced atomically, read from any thread).
        self._refresh_conditions()
        self.snapshot = None
        self._publish_snapshot()
        self.buffer.extend(self._drain())
        self.state: RunnerState = self._make_state()
        self.stats = RunnerStats(math.nan, math.nan, 0, 0, 0, 0, 0.0)

    # ------------------------------------------------------------------ public API
    @property
    def sim(self):
        """The current Simulation. Only the runner thread may call its methods while
        the runner is started; use :class:`Call` for anything else."""
        return self._sim

    def start(self) -> "Runner":
        if self._thread is not None:
            return self
        self._stop_flag = False
        self._reanchor()
        self._thread = threading.Thread(target=self._loop, name="tendonlab-runner", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread (after the current block) and join it."""
        if self._thread is None:
            return
        self.submit(_Stop())
        self._thread.join(timeout)
        self._thread = None

    def __enter__(self) -> "Runner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def submit(self, command: Command) -> Ticket:
        """Enqueue a command (thread-safe, returns at once)."""
        if not isinstance(command, Command):
            raise TypeError(f"not a runner command: {command!r}")
        with self._seq_lock:
            self._seq += 1
            seq = self._seq
        rec = CommandRecord(seq=seq, command=command, t_enqueued=time.perf_counter())
        fut: Future = Future()
        if not isinstance(command, _Stop):
            with self._records_lock:
                self._records.append(rec)
        self._queue.put(_Envelope(command, rec, fut))
        return Ticket(rec, fut)

    # Convenience wrappers (each just submits a command).
    def play(self) -> Ticket:
        return self.submit(Play())

    def pause(self) -> Ticket:
        return self.submit(Pause())

    def step(self, n_steps: int | None = None) -> Ticket:
        return self.submit(Step(n_steps))

    def reset(self) -> Ticket:
        return self.submit(Reset())

    def set_gain(self, name: str, value: float) -> Ticket:
        return self.submit(SetGain(name, float(value)))

    def set_adaptation(self, name: str, value: float) -> Ticket:
        return self.submit(SetAdaptation(name, float(value)))

    def set_frozen(self, frozen: bool) -> Ticket:
        return self.submit(SetFrozen(bool(frozen)))

    def set_speed(self, speed: float) -> Ticket:
        return self.submit(SetSpeed(float(speed)))

    def rebuild(self, preset=None, **overrides) -> Ticket:
        return self.submit(Rebuild(preset, dict(overrides)))

    def load_preset(self, preset) -> Ticket:
        return self.submit(LoadPreset(preset))

    def call(self, fn: Callable[[Any], Any], timeout: float | None = 30.0) -> Any:
        """Run ``fn(sim)`` in the runner thread (or here if not started) and return its result."""
        ticket = self.submit(Call(fn))
        if self._thread is None:
            self._drain_commands()
        return ticket.wait(timeout)

    def sync(self, timeout: float | None = 10.0) -> None:
        """Wait until every command submitted so far was applied."""
        self.call(lambda sim: None, timeout)

    def add_listener(self, fn: Callable[[RunnerEvent], None]) -> None:
        self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[RunnerEvent], None]) -> None:
        try:
            self._listeners.remove(fn)
        except ValueError:
            pass

    def samples(
        self,
        window_s: float | None = 10.0,
        max_points: int | None = None,
        keys: Iterable[str] | None = None,
    ) -> dict[str, np.ndarray]:
        """Copies of the last ``window_s`` seconds of logged samples (see SampleBuffer)."""
        return self.buffer.window(window_s, max_points, keys)

    def command_records(self) -> list[CommandRecord]:
        with self._records_lock:
            return list(self._records)

    def latencies(self, kinds: tuple[type, ...] = _CONTROLLER_COMMANDS) -> np.ndarray:
        """Enqueue -> first-step latencies [s] of the recorded commands of these types."""
        recs = self.command_records()
        return np.array([r.latency for r in recs if isinstance(r.command, kinds) and r.latency is not None])

    def wait_for(self, predicate: Callable[["Runner"], bool], timeout: float = 10.0, poll: float = 0.005) -> bool:
        """Poll ``predicate(self)`` until true or timeout; returns the last value."""
        deadline = time.perf_counter() + timeout
        while True:
            if predicate(self):
                return True
            if time.perf_counter() > deadline:
                return False
            time.sleep(poll)

    def run_blocks(self, n_blocks: int = 1) -> None:
        """Synchronous driving for tests (thread not started): apply pending commands,
        then advance one block, ``n_blocks`` times."""
        if self._thread is not None:
            raise RuntimeError("run_blocks() is for a runner whose thread is not started")
        for _ in range(n_blocks):
            self._drain_commands()
            if self._running:
                self._advance_block(self._block_size())
        self._drain_commands()
        self._flush_conditions()

    # -------------------------------------------------------------- runner thread
    def _loop(self) -> None:
        c_last = time.thread_time()
        while not self._stop_flag:
            c = time.thread_time()
            self.cpu_s += c - c_last  # CPU time of this thread [s], for measurements
            c_last = c
            try:
                self._drain_commands()
                if self._stop_flag:
                    break
                if not self._running:
                    self._wait_commands(0.05)
                    continue
                self._advance_block(self._block_size())
                self._pace()
            except Exception:  # never let the thread die: report and pause
                msg = traceback.format_exc(limit=3)
                self._running = False
                self._error = msg
                self._changed()
                self._emit("error", msg)
                self._wait_commands(0.05)

    def _wait_commands(self, timeout: float) -> bool:
        """Block up to ``timeout`` s for a command; apply it (and any others) at once.
        Returns True if a controller command (gain, adaptation, freeze) was applied."""
        try:
            env = self._queue.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return False
        self._apply(env)
        return self._drain_commands() or isinstance(env.command, _CONTROLLER_COMMANDS)

    def _pace(self) -> None:
        if not (self.pacing and math.isfinite(self._speed)):
            return
        target = self._anchor_wall + (float(self._sim.t) - self._anchor_sim) / self._speed
        now = time.perf_counter()
        if now - target > self.resync_s:
            self._resyncs += 1
            self._reanchor(keep_stats=True)
            return
        # Sleep until the target, but apply commands the moment they arrive; after a
        # gain change step at once (the pacing absorbs the early block: the next sleep
        # is longer), so the controller uses the new value within ~1 ms.
        while not self._stop_flag and self._running:
            remaining = target - time.perf_counter()
            if remaining <= 0:
                break
            if self._wait_commands(remaining):
                break

    def _reanchor(self, keep_stats: bool = False) -> None:
        """Restart pacing from now. The RTF history survives a resync (the achieved rate
        is what it is) but not a pause, reset or speed change."""
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = float(self._sim.t)
        if not keep_stats:
            self._rtf_hist.clear()
            self._rtf_hist.append((self._anchor_wall, self._anchor_sim))

    def _block_size(self) -> int:
        if self.block_steps is not None:
            return self.block_steps
        dt = float(self._sim.dt)
        if self._steps_per_s is None:
            n_cap = max(1, int(round(0.001 / dt)))  # first block: ~1 ms of sim time, measure
        else:
            n_cap = max(1, int(self._steps_per_s * self.block_wall_s))
        if self.pacing and math.isfinite(self._speed):
            n_paced = max(1, int(round(self._speed * self.block_wall_s / dt)))
            return min(n_paced, n_cap)
        return n_cap

    def _advance_block(self, n_steps: int) -> None:
        sim = self._sim
        t_start = time.perf_counter()
        if self._awaiting_step:
            for rec in self._awaiting_step:
                rec.t_first_step = t_start
            self._awaiting_step = []
        sim_t0 = float(sim.t)
        try:
            sim.advance(int(n_steps))
        except DivergenceError as exc:
            self._on_divergence(exc)
        t_end = time.perf_counter()
        dwall = t_end - t_start
        dsim = float(sim.t) - sim_t0
        steps = int(round(dsim / float(sim.dt))) if dsim > 0 else 0
        if dwall > 0 and steps > 0:
            rate = steps / dwall
            self._steps_per_s = rate if self._steps_per_s is None else 0.8 * self._steps_per_s + 0.2 * rate
        self._blocks += 1
        self._steps += steps
        self._last_block_steps = steps
        self._last_block_wall = dwall
        self._compute_hist.append((t_end, dwall, dsim))
        self._rtf_hist.append((t_end, float(sim.t)))
        self._flush_conditions()
        if (not self._running) or t_end - self._last_drain_wall >= self.drain_interval_s:
            self.buffer.extend(self._drain())
        if (not self._running) or t_end - self._last_snapshot_wall >= self.snapshot_interval_s:
            self._publish_snapshot()
        self._update_stats(t_end)

    def _publish_snapshot(self) -> None:
        self.snapshot = self._sim.snapshot()
        self._last_snapshot_wall = time.perf_counter()

    def _update_stats(self, now: float) -> None:
        horizon = 1.0  # [s] of wall time
        while len(self._rtf_hist) > 2 and now - self._rtf_hist[0][0] > horizon:
            self._rtf_hist.popleft()
        while len(self._compute_hist) > 1 and now - self._compute_hist[0][0] > horizon:
            self._compute_hist.popleft()
        rtf = math.nan
        if len(self._rtf_hist) >= 2:
            (w0, s0), (w1, s1) = self._rtf_hist[0], self._rtf_hist[-1]
            if w1 - w0 > 1e-3:
                rtf = (s1 - s0) / (w1 - w0)
        dw = sum(c[1] for c in self._compute_hist)
        ds = sum(c[2] for c in self._compute_hist)
        compute_rtf = ds / dw if dw > 0 else math.nan
        self.stats = RunnerStats(
            rtf=rtf if self._running else math.nan,
            compute_rtf=compute_rtf,
            blocks=self._blocks,
            steps=self._steps,
            resyncs=self._resyncs,
            last_block_steps=self._last_block_steps,
            last_block_wall=self._last_block_wall,
        )

    def _drain(self) -> Mapping[str, np.ndarray]:
        self._last_drain_wall = time.perf_counter()
        try:
            return self._sim.drain_samples()
        except Exception:
            return {}

    def _on_divergence(self, exc: DivergenceError) -> None:
        self._running = False  # (the snapshot is refreshed by _advance_block: not running)
        self._diverged = True
        self._divergence = str(exc)
        self._changed()
        self._emit("diverged", str(exc))

    def _drain_commands(self) -> bool:
        """Apply every queued command; True if one of them was a controller command.

        The gain conditions (a few ms) are recomputed once per batch -- while running,
        only after the next block, so that the controller steps with a new gain first."""
        controller = False
        while True:
            try:
                env = self._queue.get_nowait()
            except queue.Empty:
                break
            self._apply(env)
            controller = controller or isinstance(env.command, _CONTROLLER_COMMANDS)
        if not self._running:
            self._flush_conditions()
        return controller

    def _flush_conditions(self) -> None:
        if self._conditions_dirty:
            self._refresh_conditions()
            self._changed()

    def _apply(self, env: _Envelope) -> None:
        cmd, rec = env.command, env.record
        result = None
        try:
            result = self._execute(cmd)
        except Exception as exc:  # a bad command must not kill the runner
            rec.error = f"{type(exc).__name__}: {exc}"
            self._error = f"{cmd.kind} failed: {rec.error}"
            self._changed()
            self._emit("error", self._error)
            rec.t_applied = time.perf_counter()
            env.future.set_exception(exc)
            return
        rec.t_applied = time.perf_counter()
        rec.sim_t_applied = float(self._sim.t)
        if isinstance(cmd, (Call, _Stop)):
            rec.t_first_step = rec.t_applied
        else:
            self._awaiting_step.append(rec)
        env.future.set_result(result)

    def _execute(self, cmd: Command) -> Any:
        sim = self._sim
        if isinstance(cmd, SetGain):
            sim.set_gain(cmd.name, float(cmd.value))
            self._conditions_dirty = True  # recomputed once after the queue is drained
            self._changed()
        elif isinstance(cmd, SetAdaptation):
            sim.set_adaptation(cmd.name, float(cmd.value))
            self._conditions_dirty = True
            self._changed()
        elif isinstance(cmd, SetFrozen):
            sim.set_frozen(bool(cmd.frozen))
            self._frozen = bool(cmd.frozen)
            self._changed()
        elif isinstance(cmd, Play):
            if self._diverged:
                self._error = "the simulation diverged: reset before playing"
                self._changed()
                self._emit("error", self._error)
            elif not self._running:
                self._running = True
                self._reanchor()
                self._changed()
        elif isinstance(cmd, Pause):
            if self._running:
                self._running = False
                self.buffer.extend(self._drain())
                self._publish_snapshot()
                self._changed()
        elif isinstance(cmd, Step):
            self._running = False
            if not self._diverged:
                n = cmd.n_steps or max(1, int(round(self.step_duration / float(sim.dt))))
                self._advance_block(n)
            self._changed()
        elif isinstance(cmd, Reset):
            sim.reset()
            self._after_new_run()
            self._emit("reset", "simulation reset to t = 0")
        elif isinstance(cmd, SetSpeed):
            self._speed = self._check_speed(cmd.speed)
            self._reanchor()
            self._changed()
        elif isinstance(cmd, Rebuild):
            if cmd.preset is not None:
                preset = _resolve_preset(cmd.preset)
            else:
                preset = sim.current_preset()
            if cmd.overrides:
                preset = preset.replace(**dict(cmd.overrides))
            new_sim = self._factory(preset)  # may take a moment; raises -> old sim kept
            self._sim = new_sim
            self._after_new_run()
            self._emit("rebuilt", f"rebuilt: {getattr(preset, 'name', preset)}")
        elif isinstance(cmd, Call):
            return cmd.fn(sim)
        elif isinstance(cmd, _Stop):
            self._stop_flag = True
        else:
            raise TypeError(f"unknown command {cmd!r}")
        return None

    def _after_new_run(self) -> None:
        self._frozen = _initial_frozen(self._sim, self._frozen)
        self._diverged = False
        self._divergence = None
        self._error = None
        self._generation += 1
        self._drain()  # discard samples of the previous run
        self.buffer.clear()
        self.buffer.extend(self._drain())
        self._refresh_conditions()
        self._publish_snapshot()
        self._reanchor()
        self._compute_hist.clear()
        self._changed()

    @staticmethod
    def _check_speed(speed: float) -> float:
        speed = float(speed)
        if math.isinf(speed) and speed > 0:
            return AS_FAST_AS_POSSIBLE
        if not math.isfinite(speed) or speed <= 0:
            raise ValueError(f"speed must be > 0 or math.inf, got {speed!r}")
        return min(max(speed, SPEED_MIN), SPEED_MAX)

    def _refresh_conditions(self) -> None:
        self._conditions_dirty = False
        try:
            self._conditions = tuple(self._sim.gain_conditions())
        except Exception:
            self._conditions = ()

    def _make_state(self) -> RunnerState:
        sim = self._sim
        return RunnerState(
            running=self._running,
            speed=self._speed,
            sim_t=float(sim.t),
            gains=MappingProxyType(dict(sim.gains)),
            adaptation=MappingProxyType(dict(sim.adaptation)),
            frozen=self._frozen,
            conditions=self._conditions,
            preset=getattr(sim, "preset", None),
            diverged=self._diverged,
            divergence=self._divergence,
            error=self._error,
            generation=self._generation,
            version=self._version,
        )

    def _changed(self) -> None:
        self._version += 1
        self.state = self._make_state()

    def _emit(self, kind: str, message: str) -> None:
        ev = RunnerEvent(kind, message, float(self._sim.t), time.time())
        for fn in list(self._listeners):
            try:
                fn(ev)
            except Exception:
                traceback.print_exc()
