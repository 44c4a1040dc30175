"""Desired trajectories: analytic derivatives 1..4 against central finite differences."""
import dataclasses

import numpy as np
import pytest

from tendonlab.presets import Trajectory, load_preset
from tendonlab.trajectory import DesiredTrajectory, smoothstep9

# self-contained specs (the shipped presets may be retuned)
SINUSOID = Trajectory("sinusoid", offset=np.array([-0.8, 0.6]), amplitude=np.array([0.5, 0.4]),
                      omega=np.array([1.0, 1.6]), phase=np.array([0.0, 0.3]))
P2P = Trajectory("point_to_point", waypoints=np.array([[-0.8, 0.6], [-0.3, 0.9], [-1.2, 0.2]]),
                 segment_time=2.0, hold_time=0.5)


def _fd_check(traj, t, h, rtol):
    """Central FD of derivative k against derivative k+1, k = 0..3.

    Tolerance: rtol * max|q_d^(k+1)| over a dense grid of one period (not over t, which may
    sit where the derivatives vanish).
    """
    plus, minus, mid = traj.eval(t + h), traj.eval(t - h), traj.eval(t)
    dense = traj.eval(np.linspace(0.0, 20.0, 4001))
    for k in range(4):
        fd = (plus[k] - minus[k]) / (2.0 * h)
        scale = np.max(np.abs(dense[k + 1]))
        err = np.max(np.abs(fd - mid[k + 1])) / scale
        assert err < rtol, f"derivative {k + 1}: relative FD error {err:.2e}"


def test_sinusoid_values_and_derivatives():
    traj = DesiredTrajectory(SINUSOID)
    t = np.linspace(0.0, 20.0, 2001)
    q = traj.eval(t)
    np.testing.assert_allclose(q.q_d[:, 0], -0.8 + 0.5 * np.sin(t), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(q.q_d[:, 1], 0.6 + 0.4 * np.sin(1.6 * t + 0.3), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(q.q_d4[:, 1], 0.4 * 1.6**4 * np.sin(1.6 * t + 0.3), atol=1e-13)
    _fd_check(traj, t, 1e-5, 1e-8)


@pytest.mark.parametrize("name", ["one_link", "two_link", "three_link", "two_link_p2p"])
def test_shipped_trajectories_fd(name):
    traj = DesiredTrajectory(load_preset(name).trajectory)
    _fd_check(traj, np.linspace(-3.0, 11.0, 701) + 1.234e-3, 1e-5, 1e-7)


def _p2p():
    return DesiredTrajectory(P2P)


def test_point_to_point_waypoints_and_holds():
    traj = _p2p()
    wp = np.array([[-0.8, 0.6], [-0.3, 0.9], [-1.2, 0.2]])
    hold, seg = 0.5, 2.0
    cyc = hold + seg
    assert traj.period == pytest.approx(3 * cyc)
    for k in range(3):
        for t in (k * cyc, k * cyc + 0.25, k * cyc + hold):          # holding at waypoint k
            s = traj.eval(t)
            np.testing.assert_allclose(s.q_d, wp[k], atol=1e-12)
            for d in s[1:]:
                np.testing.assert_allclose(d, 0.0, atol=1e-12)
        mid = traj.eval(k * cyc + hold + seg / 2).q_d                  # s(1/2) = 1/2
        np.testing.assert_allclose(mid, (wp[k] + wp[(k + 1) % 3]) / 2, atol=1e-12)
    # periodic, including negative times
    t = np.linspace(-7.0, 7.0, 57)
    np.testing.assert_allclose(traj.eval(t).q_d, traj.eval(t + 3 * cyc).q_d, atol=1e-12)


def test_point_to_point_fd_inside_segments_and_across_boundaries():
    traj = _p2p()
    cyc = 2.5
    t_inside = np.linspace(0.0, 15.0, 1501) + 0.003      # grid that misses the boundaries
    _fd_check(traj, t_inside, 1e-5, 1e-7)
    # every hold/move boundary of two cycles, approached from both sides and straddled;
    # q_d^(5) jumps there, so the FD error is O(h |jump of q_d^(5)|): use a smaller h
    bounds = np.concatenate([[k * cyc, k * cyc + 0.5] for k in range(6)])
    offs = np.array([-3e-6, -1e-6, -3e-7, 0.0, 3e-7, 1e-6, 3e-6])
    t_b = (bounds[:, None] + offs[None, :]).ravel()
    _fd_check(traj, t_b, 1e-6, 1e-5)


def test_point_to_point_is_C4_at_boundaries():
    traj = _p2p()
    for tb in (0.5, 2.5, 3.0, 5.0, 7.5):
        a, b = traj.eval(tb - 1e-9), traj.eval(tb + 1e-9)
        for k in range(5):
            np.testing.assert_allclose(a[k], b[k], atol=1e-4)
        for k in range(1, 5):
            np.testing.assert_allclose(traj.eval(tb)[k], 0.0, atol=1e-12)


def test_smoothstep_properties():
    u = np.linspace(0.0, 1.0, 101)
    s = smoothstep9(u)
    np.testing.assert_allclose(s[0] + smoothstep9(1.0 - u)[0], 1.0, atol=1e-13)   # symmetric
    assert smoothstep9(0.0)[0] == 0.0 and smoothstep9(1.0)[0] == pytest.approx(1.0, abs=1e-13)
    for k in range(1, 5):
        assert abs(smoothstep9(0.0)[k]) < 1e-12 and abs(smoothstep9(1.0)[k]) < 1e-9
    assert np.all(np.diff(s[0]) >= 0)   # monotone


def test_shapes():
    for name, n in (("two_link", 2), ("two_link_p2p", 2), ("one_link", 1), ("three_link", 3)):
        traj = DesiredTrajectory(load_preset(name).trajectory)
        assert traj.n == n
        s = traj.eval(1.3)
        assert len(s) == 5 and all(x.shape == (n,) for x in s)
        s = traj.eval(np.linspace(0, 1, 7))
        assert all(x.shape == (7, n) for x in s)
        s = traj.eval(np.zeros((2, 3)))
        assert all(x.shape == (2, 3, n) for x in s)
        q_d, q_d1, q_d2, q_d3, q_d4 = traj.eval([0.0, 0.1])            # unpacks as a tuple
        assert q_d.shape == (2, n)


def test_scaled_sinusoid():
    base = DesiredTrajectory(SINUSOID)
    sc = base.scaled(0.5, 2.0)
    np.testing.assert_allclose(sc.spec.amplitude, [0.25, 0.2])
    np.testing.assert_allclose(sc.spec.omega, [2.0, 3.2])
    np.testing.assert_allclose(sc.spec.offset, base.spec.offset)
    t = np.linspace(0, 5, 51)
    np.testing.assert_allclose(sc.eval(t).q_d - base.spec.offset,
                               0.5 * (base.eval(2.0 * t).q_d - base.spec.offset), atol=1e-12)
    # composition
    np.testing.assert_allclose(base.scaled(2, 1.5).scaled(3, 2).eval(t).q_d,
                               base.scaled(6, 3).eval(t).q_d, atol=1e-12)
    # continuity of the cycle at t0 (same amplitude: no jump in q_d)
    t0 = 7.3
    c = base.scaled(1.0, 1.7, t0=t0)
    np.testing.assert_allclose(c.eval(t0).q_d, base.eval(t0).q_d, atol=1e-12)
    assert c.time_offset == 0.0      # folded into the phase: representable in a preset
    with pytest.raises(ValueError):
        base.scaled(1.0, 0.0)


def test_scaled_point_to_point():
    base = _p2p()
    sc = base.scaled(0.5, 2.0)
    wp = np.asarray(base.spec.waypoints)
    np.testing.assert_allclose(sc.spec.waypoints, wp[0] + 0.5 * (wp - wp[0]))
    assert sc.spec.segment_time == pytest.approx(1.0) and sc.spec.hold_time == pytest.approx(0.25)
    t = np.linspace(0, 10, 101)
    np.testing.assert_allclose(sc.eval(t).q_d - wp[0], 0.5 * (base.eval(2 * t).q_d - wp[0]), atol=1e-12)
    t0 = 4.1
    c = base.scaled(1.0, 0.6, t0=t0)
    np.testing.assert_allclose(c.eval(t0).q_d, base.eval(t0).q_d, atol=1e-12)
    _fd_check(c, np.linspace(0, 20, 401), 1e-6, 1e-5)


def test_single_waypoint_is_constant():
    spec = P2P
    one = dataclasses.replace(spec, waypoints=spec.waypoints[:1])
    s = DesiredTrajectory(one).eval(np.linspace(0, 10, 11))
    np.testing.assert_allclose(s.q_d, np.broadcast_to(spec.waypoints[0], (11, 2)))
    for d in s[1:]:
        np.testing.assert_allclose(d, 0.0)
