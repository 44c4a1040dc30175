"""Where numba keeps tendonlab's compiled kernels.

numba's on-disk cache checks only the source file of the function it compiled, not
the files of the functions it inlined: after an update of, say, the controller kernel,
the cached RK4 loop would still run the old controller. So the cache lives in a
directory named after a hash of every hot-path source file (and the numba version):
any change to any of them compiles afresh. Set NUMBA_CACHE_DIR to override.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

HOT_SOURCES = ("_jit.py", "control/kernel.py", "model/elastic.py", "plant.py", "sim/integrator.py",
               "sim/signals.py")


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    here = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for rel in HOT_SOURCES:
        try:
            h.update((here / rel).read_bytes())
        except OSError:
            return                      # unusual layout: leave numba's default
    try:
        from importlib.metadata import version
        h.update(version("numba").encode())
    except Exception:                   # pragma: no cover
        pass
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tendonlab" / "numba"
    path = base / h.hexdigest()[:16]
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    import sys
    if "numba" in sys.modules:          # numba already read its config: make it read it again
        from numba.core import config
        config.reload_config()
