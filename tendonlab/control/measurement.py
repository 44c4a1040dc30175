"""What the controller may measure (assumption A4 of the derivation): q, θ and the tensions.

The compiled kernel (:func:`tendonlab.control.kernel.controller_eval_for`) takes exactly these three
arrays plus its own states; :class:`Controller` accepts only a :class:`Measurement`. Link and
actuator velocities and the true parameters have no way in.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Measurement(NamedTuple):
    """One sample of the sensors: link positions [rad], actuator positions [rad], tensions [N]."""

    q: np.ndarray
    theta: np.ndarray
    tension: np.ndarray


class ControlOutput(NamedTuple):
    tau_a: np.ndarray        # actuator torques (48) [N m]
    dxc: np.ndarray          # derivative of the controller states
    eta_f: np.ndarray        # (11) [N]
    eta_L: np.ndarray        # (39)
    u_L: np.ndarray          # (41)
    f_d: np.ndarray          # (13) [N]
    K_f: float               # (43)
    K_L: float               # (49)
    phi_r_hat: np.ndarray    # (21)
