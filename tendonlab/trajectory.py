"""Desired joint trajectories q_d(t) and their analytic time derivatives 1..4.

The controller needs q_d in C^4 (derivation [D0] A5: the second derivative of the desired
regressor Y_d uses q_d^(4)). Two kinds (``preset.trajectory.kind``):

* ``"sinusoid"``, per joint::

      q_d(t) = offset + amplitude * sin(omega t + phase)            [rad]

* ``"point_to_point"`` through waypoints w_0, ..., w_{K-1} [rad], cycling back to w_0: at each
  waypoint hold for hold_time [s], then move to the next one in segment_time T_s [s] along::

      q_d = w_k + (w_{k+1} - w_k) s(u),   u = (t - t_k) / T_s in [0, 1],
      s(u) = 126u^5 - 420u^6 + 540u^7 - 315u^8 + 70u^9,

  the 9th-order smoothstep with s(0) = 0, s(1) = 1 and s', s'', s''', s'''' = 0 at both ends,
  so q_d is C^4 everywhere (its 5th derivative jumps at the segment ends). The cycle starts
  with the hold at w_0 at t = 0, and has period K (hold_time + T_s).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from tendonlab.presets import TRAJECTORY_KINDS, Trajectory

__all__ = ["DesiredTrajectory", "TrajectorySample", "smoothstep9"]

# s(u) = sum_k c_k u^k, k = 5..9
_S_COEF = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0])


def _poly_derivs(coef: np.ndarray, order: int) -> list[np.ndarray]:
    out = [coef]
    for _ in range(order):
        c = out[-1]
        out.append(c[1:] * np.arange(1, len(c)))
    return out


_S_DERIVS = _poly_derivs(_S_COEF, 4)   # coefficients of s, s', ..., s''''


def smoothstep9(u: Any) -> tuple[np.ndarray, ...]:
    """(s, s', s'', s''', s'''') of the C^4 smoothstep at u, clipped to [0, 1] (dimensionless)."""
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return tuple(np.polynomial.polynomial.polyval(u, c) for c in _S_DERIVS)


class TrajectorySample(NamedTuple):
    """q_d(t) and its time derivatives; each of shape t.shape + (n,)."""

    q_d: np.ndarray     # [rad]
    q_d1: np.ndarray    # [rad/s]
    q_d2: np.ndarray    # [rad/s^2]
    q_d3: np.ndarray    # [rad/s^3]
    q_d4: np.ndarray    # [rad/s^4]


class DesiredTrajectory:
    """Evaluates a :class:`tendonlab.presets.Trajectory`.

    ``DesiredTrajectory(preset.trajectory)``; ``time_offset`` [s] shifts the time axis,
    q_d(t) = q_shape(t - time_offset) (it is only nonzero for point-to-point trajectories
    made by :meth:`scaled` with ``t0``; sinusoids fold it into their phase).
    """

    def __init__(self, spec: Trajectory, *, time_offset: float = 0.0):
        if spec.kind not in TRAJECTORY_KINDS:
            raise ValueError(f"unknown trajectory kind {spec.kind!r}")
        self.spec = spec
        self.kind = spec.kind
        self.n = spec.n
        self.time_offset = float(time_offset)
        if self.kind == "sinusoid":
            self._off = np.asarray(spec.offset, dtype=np.float64)
            self._amp = np.asarray(spec.amplitude, dtype=np.float64)
            self._om = np.asarray(spec.omega, dtype=np.float64)
            self._ph = np.asarray(spec.phase, dtype=np.float64)
        else:
            self._wp = np.asarray(spec.waypoints, dtype=np.float64)           # (K, n)
            self._delta = np.roll(self._wp, -1, axis=0) - self._wp            # w_{k+1} - w_k
            self._Ts = float(spec.segment_time)
            self._Th = float(spec.hold_time)

    @property
    def period(self) -> float | None:
        """Period [s] of a point-to-point cycle, or of a sinusoid with one common omega; else None."""
        if self.kind == "point_to_point":
            return self._wp.shape[0] * (self._Th + self._Ts)
        om = self._om[self._amp != 0.0]
        if om.size and np.all(om == om[0]) and om[0] > 0:
            return 2.0 * math.pi / float(om[0])
        return None

    def eval(self, t: Any) -> TrajectorySample:
        """q_d and its derivatives 1..4 at time(s) t [s].

        Scalar t gives arrays of shape (n,); an array t of shape (N,) gives (N, n) (generally
        t.shape + (n,)).
        """
        t = np.asarray(t, dtype=np.float64) - self.time_offset
        if self.kind == "sinusoid":
            x = self._om * t[..., None] + self._ph
            s, c = np.sin(x), np.cos(x)
            a, w = self._amp, self._om
            return TrajectorySample(self._off + a * s, a * w * c, -a * w**2 * s,
                                    -a * w**3 * c, a * w**4 * s)
        K = self._wp.shape[0]
        cycle = self._Th + self._Ts
        tm = np.mod(t, K * cycle)
        k = np.clip(np.floor(tm / cycle).astype(np.int64), 0, K - 1)
        u = (tm - k * cycle - self._Th) / self._Ts        # < 0 while holding
        ds = smoothstep9(u)                               # clipped: s = 0 / 1, s^(j) = 0 outside
        w0, d = self._wp[k], self._delta[k]               # t.shape + (n,)
        out = [w0 + d * ds[0][..., None]]
        for j in range(1, 5):
            out.append(d * (ds[j] / self._Ts**j)[..., None])
        return TrajectorySample(*out)

    __call__ = eval

    def scaled(self, amplitude_scale: float = 1.0, frequency_scale: float = 1.0, *,
               t0: float = 0.0) -> "DesiredTrajectory":
        """A new trajectory with scaled amplitude and speed (relative to this one).

        Sinusoid: amplitude *= amplitude_scale, omega *= frequency_scale (offset unchanged).
        Point-to-point: waypoints w_k -> w_0 + amplitude_scale (w_k - w_0), segment_time and
        hold_time /= frequency_scale.

        ``t0`` [s]: the new trajectory is at the same point of its cycle at t = t0 as this one
        (for a sinusoid the phase is adjusted, for point-to-point the time offset), so changing
        the speed at run time does not jump along the cycle. With the default t0 = 0 the
        result is the plain scaling (of a trajectory without time offset).
        Scales compose: ``a.scaled(2, 1).scaled(3, 1)`` equals ``a.scaled(6, 1)``.
        """
        a = float(amplitude_scale)
        f = float(frequency_scale)
        if not (math.isfinite(a) and math.isfinite(f)) or f <= 0.0:
            raise ValueError(f"need finite scales and frequency_scale > 0, got {a!r}, {f!r}")
        t0 = float(t0)
        # new time offset: f (t0 - tau_new) = t0 - tau_old
        tau = t0 - (t0 - self.time_offset) / f
        sp = self.spec
        if self.kind == "sinusoid":
            omega = self._om * f
            phase = self._ph - omega * tau                # fold the time offset into the phase
            phase = np.mod(phase + math.pi, 2.0 * math.pi) - math.pi
            new = dataclasses.replace(sp, amplitude=_ro(self._amp * a), omega=_ro(omega),
                                      phase=_ro(phase))
            return DesiredTrajectory(new)
        wp = self._wp[0] + a * (self._wp - self._wp[0])
        new = dataclasses.replace(sp, waypoints=_ro(wp), segment_time=self._Ts / f,
                                  hold_time=self._Th / f)
        return DesiredTrajectory(new, time_offset=tau)

    def __repr__(self) -> str:
        extra = f", time_offset={self.time_offset:g}" if self.time_offset else ""
        return f"DesiredTrajectory({self.spec!r}{extra})"


def _ro(a: Any) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a
