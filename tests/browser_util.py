"""Shared bits of the browser tests: which Simulation to drive, and the skip/fail rule."""
from __future__ import annotations

import os

import pytest

from tendonlab.dashboard.browser import find_chromium


def require_chromium() -> str:
    """Chromium + playwright, or skip -- but in CI (env CI set) a missing browser fails."""
    problem = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:
        problem = f"playwright not installed: {exc}"
    exe = find_chromium()
    if exe is None and problem is None:
        problem = "Chromium not found (apt-get install chromium)"
    if problem is not None:
        if os.environ.get("CI"):
            pytest.fail(f"{problem} -- required in CI")
        pytest.skip(problem)
    return exe


def real_simulation_works(preset) -> bool:
    """True if the real Simulation builds and advances a little without diverging."""
    if os.environ.get("TENDONLAB_FAKE_SIM"):
        return False
    try:
        from tendonlab.sim.simulation import Simulation

        sim = Simulation(preset)
        sim.advance(200)
        return True
    except Exception:
        return False


def sim_factory_for(preset):
    """The real Simulation when it works, else the FakeSimulation of tests/fake_sim.py."""
    if real_simulation_works(preset):
        from tendonlab.sim.simulation import Simulation

        return Simulation, True
    from fake_sim import FakeSimulation

    return FakeSimulation, False
