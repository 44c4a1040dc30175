"""Browser dashboard (viser): ``serve(preset)`` starts it; see :mod:`tendonlab.dashboard.app`."""
from .app import Dashboard, serve

__all__ = ["Dashboard", "serve"]
