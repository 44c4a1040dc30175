"""tendonlab: an interactive lab for the adaptive partial-state-feedback control of
tendon-driven robot arms (Okur, Zergeroglu, Tatlicioglu, Aksoy).

Python API::

    import tendonlab
    preset = tendonlab.load_preset("two_link", **{"gains.k": 2.0})
    result = tendonlab.simulate(preset, 5.0)      # a SimResult: result.t, result.e, ..., result.save("run.npz")
"""
__version__ = "0.1.0"

from . import _cache as _cache_config

_cache_config.configure()          # before any numba import: see tendonlab/_cache.py

__all__ = ["load_preset", "simulate", "Simulation", "SimResult", "Measurement", "__version__"]


def __getattr__(name):
    # lazy, so that `tendonlab --help` and preset validation start without numba/pinocchio
    if name == "load_preset":
        from .presets import load_preset
        return load_preset
    if name == "simulate":
        from .sim.api import simulate
        return simulate
    if name == "Simulation":
        from .sim.simulation import Simulation
        return Simulation
    if name == "SimResult":
        from .sim.result import SimResult
        return SimResult
    if name == "Measurement":
        from .control.measurement import Measurement
        return Measurement
    raise AttributeError(f"module 'tendonlab' has no attribute {name!r}")
