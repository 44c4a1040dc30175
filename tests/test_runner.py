"""Tests of tendonlab.sim.runner (no browser; pacing off except where pacing is the subject).

Most tests drive the runner with FakeSimulation (tests/fake_sim.py, same API, cheap);
the last ones use the real Simulation when it can be built.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from fake_sim import FakePreset, FakeSimulation
from tendonlab.sim.runner import (
    AS_FAST_AS_POSSIBLE,
    Call,
    LoadPreset,
    Pause,
    Play,
    Rebuild,
    Reset,
    Runner,
    SampleBuffer,
    SetAdaptation,
    SetFrozen,
    SetGain,
    SetSpeed,
    Step,
)


def make_runner(**kw) -> Runner:
    kw.setdefault("pacing", False)
    kw.setdefault("block_steps", 10)
    kw.setdefault("snapshot_interval_s", 0.0)
    kw.setdefault("drain_interval_s", 0.0)
    return Runner(FakeSimulation(), sim_factory=FakeSimulation, **kw)


# ----------------------------------------------------------------- between blocks only
def test_gain_lands_exactly_at_a_block_boundary():
    r = make_runner(block_steps=7)
    r.run_blocks(3)
    r.submit(SetGain("k", 2.5))
    r.run_blocks(2)
    sim = r.sim
    assert sim.gain_log == [(21, "k", 2.5)]  # applied after 3 blocks of 7 steps
    assert 21 in sim.block_boundaries
    assert r.state.gains["k"] == 2.5
    assert sim.steps == 35


def test_commands_from_other_threads_never_land_mid_advance():
    r = make_runner(block_steps=13)
    stop = threading.Event()

    def hammer(name):
        i = 0
        while not stop.is_set():
            r.submit(SetGain(name, 1.0 + (i % 5)))
            r.submit(SetAdaptation("Gamma", 0.1 + 0.01 * (i % 3)))
            i += 1
            time.sleep(0.0002)

    threads = [threading.Thread(target=hammer, args=(g,)) for g in ("k", "alpha1", "kf")]
    with r:
        for t in threads:
            t.start()
        assert r.wait_for(lambda rr: rr.stats.blocks > 200, timeout=20)
        stop.set()
        for t in threads:
            t.join()
        r.sync()
    sim = r.sim
    assert sim.violations == []
    assert len(sim.gain_log) > 50
    boundaries = set(sim.block_boundaries)
    assert all(step in boundaries for step, _, _ in sim.gain_log)


# --------------------------------------------------------------- play / pause / step
def test_pause_step_play():
    r = make_runner(playing=False, block_steps=10)
    r.run_blocks(5)
    assert r.sim.steps == 0 and not r.state.running
    r.submit(Step(n_steps=4))
    r.run_blocks(1)
    assert r.sim.steps == 4
    assert r.snapshot.t == pytest.approx(4 * r.sim.dt)
    r.submit(Play())
    r.run_blocks(3)
    assert r.state.running
    assert r.sim.steps == 4 + 30  # Play is applied before the first of the 3 blocks
    r.submit(Pause())
    r.run_blocks(3)
    steps = r.sim.steps
    r.run_blocks(3)
    assert r.sim.steps == steps and not r.state.running


def test_step_pauses_a_running_sim_and_uses_step_duration():
    r = make_runner(step_duration=0.01)
    r.run_blocks(2)
    r.submit(Step())
    before = r.sim.steps
    r.run_blocks(1)
    assert not r.state.running
    assert r.sim.steps == before + round(0.01 / r.sim.dt)


def test_reset_restarts_and_clears_the_plot_buffer():
    r = make_runner()
    r.run_blocks(50)
    assert r.snapshot.t > 0.2
    gen = r.state.generation
    assert len(r.samples(None)["t"]) > 100
    r.submit(Reset())
    r.run_blocks(0)
    assert r.snapshot.t == 0.0
    assert r.state.generation == gen + 1
    assert len(r.buffer) <= 1
    r.run_blocks(5)
    t = r.samples(None)["t"]
    assert t[0] >= 0 and t[-1] == pytest.approx(r.sim.t)


# ---------------------------------------------------------------------- divergence
def test_divergence_pauses_reports_and_reset_recovers():
    events = []
    r = make_runner(block_steps=50)
    r.add_listener(events.append)
    r.submit(SetGain("kn1", 1e6))
    with r:
        assert r.wait_for(lambda rr: rr.state.diverged, timeout=20)
        st = r.state
        assert not st.running
        assert "diverged" in st.divergence and "1e3" in st.divergence
        assert any(ev.kind == "diverged" for ev in events)
        # The runner keeps serving: a Call still works; play is refused until reset.
        assert r.call(lambda sim: sim.diverged) is True
        r.submit(Play())
        r.sync()
        assert not r.state.running and "reset" in r.state.error
        # Reset recovers.
        r.submit(SetGain("kn1", 2.0))
        r.submit(Reset())
        r.submit(Play())
        r.sync()
        assert not r.state.diverged and r.state.divergence is None
        assert r.wait_for(lambda rr: rr.snapshot.t > 0.05, timeout=10)
        assert r.alive


def test_bad_command_is_reported_and_runner_keeps_going():
    events = []
    r = make_runner()
    r.add_listener(events.append)
    with r:
        ticket = r.submit(SetGain("no_such_gain", 1.0))
        with pytest.raises(KeyError):
            ticket.wait(5)
        assert "no_such_gain" in r.state.error
        t0 = r.snapshot.t
        assert r.wait_for(lambda rr: rr.snapshot.t > t0 + 0.05, timeout=10)
    assert any(ev.kind == "error" for ev in events)


# ------------------------------------------------------------------------- rebuild
def test_rebuild_keeps_current_gains_and_applies_overrides():
    r = make_runner()
    r.submit(SetGain("k", 3.0))
    r.run_blocks(10)
    old = r.sim
    r.submit(Rebuild(overrides={"mismatch.payload_mass": 0.25}))
    r.run_blocks(0)
    assert r.sim is not old
    assert r.sim.preset.payload_mass == 0.25
    assert r.state.gains["k"] == 3.0
    assert r.snapshot.t == 0.0 and r.state.generation == 1

    r.submit(LoadPreset(FakePreset(name="other", n=3, m=4)))
    r.run_blocks(2)
    assert r.sim.n == 3 and r.state.gains["k"] == FakePreset().gains["k"]
    assert r.samples(None)["e"].shape[1] == 3


def test_failed_rebuild_keeps_the_old_simulation():
    def factory(preset):
        if preset.payload_mass > 1:
            raise ValueError("payload too heavy for the fake")
        return FakeSimulation(preset)

    r = Runner(FakeSimulation(), sim_factory=factory, pacing=False, block_steps=10)
    old = r.sim
    r.submit(Rebuild(overrides={"mismatch.payload_mass": 5.0}))
    r.run_blocks(2)
    assert r.sim is old and "payload too heavy" in r.state.error
    assert r.sim.steps == 20


def test_set_frozen_and_adaptation():
    r = make_runner()
    r.submit(SetFrozen(True))
    r.submit(SetAdaptation("Gamma", 5.0))
    r.run_blocks(1)
    assert r.state.frozen and r.sim.frozen
    assert r.state.adaptation["Gamma"] == 5.0


def test_call_runs_in_runner_thread():
    r = make_runner()
    with r:
        name = r.call(lambda sim: threading.current_thread().name)
    assert name == "tendonlab-runner"
    assert r.submit(Call(lambda sim: 42)) is not None


# -------------------------------------------------------------------------- buffers
def test_sample_buffer_is_bounded_and_ordered():
    r = make_runner(buffer_rows=500, block_steps=100)
    r.run_blocks(200)  # 20000 steps -> 10000 logged rows
    assert len(r.buffer) == 500
    assert r.buffer.total_rows > 9000
    assert r.buffer._arrays["t"].shape[0] == 500  # memory fixed
    w = r.samples(None)
    assert np.all(np.diff(w["t"]) > 0)
    assert w["t"][-1] == pytest.approx(r.sim.t)
    w = r.samples(0.1)
    assert w["t"][-1] - w["t"][0] <= 0.1 + 1e-9
    d = r.samples(None, max_points=60)
    assert len(d["t"]) <= 60 and d["t"][-1] == w["t"][-1]
    assert d["e"].shape == (len(d["t"]), 2)


def test_sample_buffer_decimation_is_stable_as_window_slides():
    buf = SampleBuffer(1000)
    t = np.arange(3000) * 1e-3
    buf.extend({"t": t[:1500], "x": t[:1500]})
    a = buf.window(None, max_points=100)["t"]
    buf.extend({"t": t[1500:1510], "x": t[1500:1510]})
    b = buf.window(None, max_points=100)["t"]
    common = np.intersect1d(a[:-1], b[:-1])
    assert len(common) >= len(a) - 3  # the same rows are kept: no flicker


def test_sample_buffer_larger_extend_than_capacity():
    buf = SampleBuffer(10)
    buf.extend({"t": np.arange(25.0), "x": np.arange(25.0)[:, None] * np.ones((1, 2))})
    w = buf.window(None)
    assert np.array_equal(w["t"], np.arange(15.0, 25.0))
    assert w["x"].shape == (10, 2)


# ------------------------------------------------------------------- latency, pacing
def test_latency_bookkeeping():
    r = make_runner(pacing=True, block_steps=None, speed=1.0)
    with r:
        assert r.wait_for(lambda rr: rr.stats.blocks > 5, timeout=10)
        tickets = []
        for i in range(5):
            tickets.append(r.submit(SetGain("k", 1.0 + i)))
            time.sleep(0.03)
        assert r.wait_for(lambda rr: all(tk.record.t_first_step is not None for tk in tickets), 5)
    for tk in tickets:
        rec = tk.record
        assert rec.t_enqueued <= rec.t_applied <= rec.t_first_step
        assert rec.latency < 0.05  # applied while sleeping between blocks, not after them
        assert rec.sim_t_applied is not None
    lat = r.latencies()
    assert len(lat) >= 5
    assert np.median(lat) < 0.01  # a gain change cuts the pacing sleep short


def test_pacing_follows_wall_clock_and_speed():
    r = make_runner(pacing=True, block_steps=None, speed=1.0)
    with r:
        t0_wall, t0_sim = time.perf_counter(), r.snapshot.t
        time.sleep(0.6)
        dsim = r.snapshot.t - t0_sim
        dwall = time.perf_counter() - t0_wall
        assert dsim == pytest.approx(dwall, abs=0.12)
        assert r.stats.rtf == pytest.approx(1.0, rel=0.2)
        r.submit(SetSpeed(0.25))
        time.sleep(0.5)
        assert r.stats.rtf == pytest.approx(0.25, rel=0.3)
        r.submit(SetSpeed(AS_FAST_AS_POSSIBLE))
        time.sleep(0.4)
        assert r.state.speed == math.inf
        assert r.stats.rtf > 1.5  # the fake is far faster than real time
        assert r.stats.last_block_wall < 0.03  # blocks stay short: commands land quickly


def test_speed_is_clamped():
    r = make_runner()
    r.submit(SetSpeed(1000.0))
    r.run_blocks(0)
    assert r.state.speed == 10.0
    r.submit(SetSpeed(0.001))
    r.run_blocks(0)
    assert r.state.speed == 0.1


class SlowFake(FakeSimulation):
    def advance(self, n_steps):
        time.sleep(0.02)  # 20 ms of compute per block
        return super().advance(n_steps)


def test_resyncs_instead_of_racing_when_behind():
    r = Runner(SlowFake(), sim_factory=SlowFake, pacing=True, speed=10.0, block_steps=10)
    with r:
        time.sleep(0.8)
    # 10 steps * 0.5 ms per 20 ms block = 0.25x achievable, 10x requested: always behind.
    assert r.stats.resyncs >= 2
    assert r.stats.rtf < 0.5


# ------------------------------------------------------------------- real simulation
def _real_preset():
    try:
        from tendonlab.presets import list_presets, load_preset
        from tendonlab.sim.simulation import Simulation  # noqa: F401
    except ImportError as exc:  # pragma: no cover - before the lead's Simulation exists
        pytest.skip(f"real Simulation not available yet: {exc}")
    names = [p.stem for p in list_presets()]
    return load_preset("two_link" if "two_link" in names else names[0])


def test_real_simulation_gain_change_pause_reset():
    preset = _real_preset()
    r = Runner(preset, pacing=False)
    k0 = r.state.gains["k"]
    with r:
        assert r.wait_for(lambda rr: rr.snapshot.t > 0.05, timeout=60)
        tk = r.submit(SetGain("k", k0 * 2))
        tk.wait(10)
        assert r.call(lambda sim: sim.gains["k"]) == pytest.approx(k0 * 2)
        assert r.wait_for(lambda rr: tk.record.t_first_step is not None, timeout=10)
        r.submit(Pause())
        r.sync()
        t_paused = r.snapshot.t
        time.sleep(0.1)
        assert r.snapshot.t == t_paused
        r.submit(Reset())
        r.sync()
        assert r.snapshot.t == 0.0
        w = r.samples(None)
        assert len(w.get("t", ())) <= 2
    snap = r.snapshot
    assert snap.q.shape == (preset.n,) and snap.tension.shape == (preset.m,)


def test_gain_conditions_follow_the_gains():
    r = make_runner()
    assert r.state.conditions[0].holds is True
    for v in (10.0, 100.0, 1e4):  # a burst: the conditions are recomputed once, at the end
        r.submit(SetGain("kn1", v))
    r.run_blocks(0)
    assert r.state.conditions[0].holds is False
    assert r.state.conditions[1].holds is None  # "cannot be certified" passes through
