"""Layout of the flat closed-loop state vector integrated by RK4."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.kernel import CtrlLayout


@dataclass(frozen=True)
class Layout:
    """``x = [q | qdot | theta | thetadot | controller (CtrlLayout) | e_f6 | phi_r14]``."""

    n: int
    m: int
    p: int
    ctrl: CtrlLayout

    @classmethod
    def make(cls, n: int, m: int, p: int) -> "Layout":
        return cls(n=n, m=m, p=p, ctrl=CtrlLayout.make(n, m, p))

    @property
    def oc(self) -> int:          # start of the controller states
        return 2 * self.n + 2 * self.m

    @property
    def nc(self) -> int:
        return self.ctrl.size

    @property
    def ot(self) -> int:          # start of the truth-only states
        return self.oc + self.nc

    @property
    def size(self) -> int:
        return self.ot + self.n + self.p

    # ---- views into a state vector or a stack of them (last axis) ----------------------------
    def q(self, x):
        return x[..., 0:self.n]

    def qdot(self, x):
        return x[..., self.n:2 * self.n]

    def theta(self, x):
        return x[..., 2 * self.n:2 * self.n + self.m]

    def thetadot(self, x):
        return x[..., 2 * self.n + self.m:2 * self.n + 2 * self.m]

    def ctrl_part(self, x, name: str, size: int):
        o = self.oc + getattr(self.ctrl, name)
        return x[..., o:o + size]

    def w(self, x):
        return self.ctrl_part(x, "w", self.n)

    def phi1(self, x):
        return self.ctrl_part(x, "phi1", 2 * self.m)

    def phi2(self, x):
        return self.ctrl_part(x, "phi2", 2 * self.m)

    def filt(self, x, name: str):
        """One of the (27) filters ``eps0``, ``eps1``, ``eps2``, ``v0`` as (…, 2m) = [x1 (m); x2 (m)]."""
        return self.ctrl_part(x, name, 2 * self.m)

    def e_f6(self, x):
        return x[..., self.ot:self.ot + self.n]

    def phi_r14(self, x):
        return x[..., self.ot + self.n:self.ot + self.n + self.p]

    def empty(self) -> np.ndarray:
        return np.zeros(self.size)
