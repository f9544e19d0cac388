"""The numba twins agree with geometry.py; platform motions; the crane-geometry helper."""

import numpy as np
import pytest

from pipeline.model import crane_points, log_motion, sinusoidal_motion, still_motion
from pipeline.model import nbkin
from pipeline.model.geometry import ship_to_world, swing_direction, swing_direction_partials
from pipeline.platform_log import PlatformLog
from pipeline.session import Excitation

RNG = np.random.default_rng(3)


def test_swing_frame_matches_geometry_and_its_derivatives():
    for theta, psi in RNG.uniform(-1.2, 1.2, size=(20, 2)):
        u, ut, up, utt, utp = (np.array(v) for v in nbkin.swing_frame(theta, psi))
        assert np.allclose(u, swing_direction(theta, psi), atol=1e-15)
        assert np.allclose(ut, swing_direction_partials(theta, psi)[0], atol=1e-15)
        h = 1e-5
        d_th = (swing_direction_partials(theta + h, psi)[0] - swing_direction_partials(theta - h, psi)[0]) / (2 * h)
        d_tp = (swing_direction_partials(theta, psi + h)[0] - swing_direction_partials(theta, psi - h)[0]) / (2 * h)
        d_ps = (swing_direction(theta, psi + h) - swing_direction(theta, psi - h)) / (2 * h)
        assert np.allclose(up, d_ps, atol=1e-9)
        assert np.allclose(utt, d_th, atol=1e-9)
        assert np.allclose(utp, d_tp, atol=1e-9)


def _log(t, roll, pitch, yaw=None, heave=None):
    z = np.zeros_like(t)
    return PlatformLog(t_s=t, roll=roll, pitch=pitch, yaw=z if yaw is None else yaw, surge=z, sway=z,
                       heave=z if heave is None else heave)


def test_point_kinematics_match_ship_to_world_differences():
    t = np.linspace(0, 30, 3001)
    log = _log(t, 0.1 * np.sin(0.5 * t), 0.05 * np.sin(0.9 * t + 1), 0.2 * np.sin(0.3 * t), 0.3 * np.sin(0.7 * t))
    motion = log_motion(log, offset_s=2.0, drift_ppm=500.0)
    p_S = np.array([1.18, 0.3, 2.21])
    tq = np.linspace(5, 20, 7)
    pos, vel, acc = motion.point_kinematics(p_S, tq)
    roll, pitch, yaw, trans = motion.pose(tq)
    assert np.allclose(pos, ship_to_world(p_S, roll, pitch, yaw, trans), atol=1e-14)
    h = 1e-3
    fd = [motion.point(p_S, tq + k * h) for k in (-1, 0, 1)]
    assert np.allclose(vel, (fd[2] - fd[0]) / (2 * h), atol=1e-6)
    assert np.allclose(acc, (fd[2] - 2 * fd[1] + fd[0]) / h**2, atol=1e-4)
    # the clock mapping t_platform = offset + (1 + drift 1e-6) t_camera
    assert np.allclose(roll, 0.1 * np.sin(0.5 * (2.0 + 1.0005 * tq)), atol=1e-6)


def test_sinusoidal_motion_follows_table_1_and_still_is_level():
    motion = sinusoidal_motion(Excitation(9.0, 2.0, 14.8, 6.0))
    t = np.array([14.8 / 4, 1.5])
    roll, pitch, yaw, trans = motion.pose(t)
    assert roll[0] == pytest.approx(np.radians(9.0))
    assert pitch[1] == pytest.approx(np.radians(2.0))
    assert np.all(yaw == 0) and np.all(trans == 0)
    assert np.allclose(still_motion().point([1, 2, 3], [0.0, 5.0]), [[1, 2, 3], [1, 2, 3]])


def test_noisy_log_gives_smooth_acceleration():
    t = np.arange(0, 40, 0.01)
    roll = np.radians(9) * np.sin(2 * np.pi * t / 14.8) + RNG.normal(0, np.radians(0.01), t.size)
    motion = log_motion(_log(t, roll, np.zeros_like(t)))
    exact = sinusoidal_motion(Excitation(9.0, 0.0, 14.8, 6.0))
    tq = np.linspace(5, 35, 50)
    acc = motion.point_kinematics([1.18, 0, 2.21], tq)[2]
    acc_true = exact.point_kinematics([1.18, 0, 2.21], tq)[2]
    # raw second differences of this log would carry ~1 m/s^2 of noise
    assert np.max(np.abs(acc - acc_true)) < 0.02


def test_crane_points_reproduce_the_contract_example():
    pts = crane_points(np.radians(10), np.radians(45), 1.7, 0.32, 0.25, 0.75, 1.2)
    expect = dict(A=[1.18, 0, 2.21], C=[1.67, 0, 2.30], J=[0.84, -0.78, 2.15], Q=[0.84, 0.78, 2.15])
    for name, value in expect.items():
        assert np.allclose(pts[name], value, atol=0.006), name
