"""Exception hierarchy of tendonlab.

Every error a user can cause by bad input is a :class:`TendonlabError`; the CLI
turns it into one line on stderr and a non-zero exit code, without a traceback.
"""
from __future__ import annotations


class TendonlabError(Exception):
    """Base class of all errors a user can act on."""

    exit_code = 2


class PresetError(TendonlabError):
    """A preset (or an override of it) is malformed.

    The message always names the file, the key and the offending value.
    """

    def __init__(self, file, key: str, value, reason: str):
        self.file = str(file) if file is not None else "<overrides>"
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"{self.file}: {key} = {value!r}: {reason}")


class ModelError(TendonlabError):
    """The URDF, a mesh or the tendon routing cannot be used."""


class DivergenceError(TendonlabError):
    """The simulation produced non-finite or absurd states.

    ``t`` is the simulated time of the last good state; the data up to it is kept.
    """

    exit_code = 1

    def __init__(self, t: float, reason: str):
        self.t = t
        self.reason = reason
        super().__init__(f"simulation diverged at t = {t:.6g} s: {reason}")
