"""Physics of the rig model: conservation, normal modes, classic limits, resonance."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from model_cases import FREE, Q0
from pipeline.model import mechanical_energy, natural_frequencies, simulate, sinusoidal_motion, still_motion
from pipeline.session import Excitation


def test_energy_is_conserved_without_damping_device_or_excitation():
    t = np.linspace(0, 20, 401)
    r = simulate(FREE, still_motion(), Q0, np.array([0.1, -0.2, 0.3, 0.0]), t, rtol=1e-13, atol=1e-13)
    E = mechanical_energy(FREE, r.q, r.qd)
    rest = mechanical_energy(FREE, np.zeros((1, 4)), np.zeros((1, 4)))[0]
    drift = np.max(np.abs(E - E[0])) / (E[0] - rest)  # relative to the swing's own energy
    assert drift < 1e-8


def test_energy_check_detects_damping():
    t = np.linspace(0, 5, 101)
    damped = dataclasses.replace(FREE, damping=np.array([0.01, 0, 0, 0]))
    r = simulate(damped, still_motion(), Q0, np.zeros(4), t, rtol=1e-12, atol=1e-12)
    E = mechanical_energy(damped, r.q, r.qd)
    assert E[-1] < E[0] - 1e-4


def _zero_crossing_period(t, x):
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return np.mean(np.diff(tc))


@pytest.mark.parametrize("plane", ["in_plane", "out_of_plane"])
def test_small_oscillation_frequencies_match_linearized_modes(plane):
    p = FREE
    m1, m2, L1, L2, g = p.m1, p.m2, p.L1, p.L2, p.g
    M = np.array([[(m1 + m2) * L1**2, m2 * L1 * L2], [m2 * L1 * L2, m2 * L2**2]])
    K = g * np.diag([(m1 + m2) * L1, m2 * L2])
    w2, vecs = np.linalg.eig(np.linalg.solve(M, K))
    expect = natural_frequencies(p)[plane]
    assert np.allclose(np.sort(np.sqrt(w2)), expect, rtol=1e-12)
    idx = [0, 2] if plane == "in_plane" else [1, 3]
    t = np.linspace(0, 20, 20001)
    for k in range(2):
        q0 = np.zeros(4)
        q0[idx] = 0.005 * vecs[:, k] / np.max(np.abs(vecs[:, k]))
        r = simulate(p, still_motion(), q0, np.zeros(4), t, rtol=1e-11, atol=1e-13, with_forces=False)
        w_sim = 2 * np.pi / _zero_crossing_period(t, r.q[:, idx[0]])
        assert w_sim == pytest.approx(np.sqrt(w2[k]), rel=5e-3)
        assert np.max(np.abs(r.q[:, [i for i in range(4) if i not in idx]])) < 1e-12  # the other plane stays at rest


def _planar_double_pendulum(t, y, m1, m2, L1, L2, g):
    """The textbook planar double pendulum, angles from the vertical."""
    th1, th2, w1, w2 = y
    d = th1 - th2
    A = np.array([[(m1 + m2) * L1, m2 * L2 * np.cos(d)], [L1 * np.cos(d), L2]])
    b = np.array([-m2 * L2 * w2**2 * np.sin(d) - (m1 + m2) * g * np.sin(th1), L1 * w1**2 * np.sin(d) - g * np.sin(th2)])
    a1, a2 = np.linalg.solve(A, b)
    return [w1, w2, a1, a2]


def test_planar_limit_is_the_classic_double_pendulum():
    p = dataclasses.replace(FREE, m1=5.0, m2=10.0)
    t = np.linspace(0, 10, 501)
    q0 = np.radians([20.0, 0.0, -20.0, 0.0])
    r = simulate(p, still_motion(), q0, np.zeros(4), t, rtol=1e-12, atol=1e-12)
    ref = solve_ivp(_planar_double_pendulum, (0, 10), [q0[0], q0[2], 0, 0], t_eval=t, rtol=1e-12, atol=1e-12,
                    method="DOP853", args=(p.m1, p.m2, p.L1, p.L2, p.g))
    assert np.max(np.abs(r.q[:, [0, 2]] - ref.y[:2].T)) < 1e-8
    assert np.all(r.q[:, [1, 3]] == 0.0)


def test_single_pendulum_limit():
    p = dataclasses.replace(FREE, m2=None, L2=None)
    t = np.linspace(0, 10, 501)
    r = simulate(p, still_motion(), np.radians([30.0, 0, 0, 0]), np.zeros(4), t, rtol=1e-12, atol=1e-12)
    ref = solve_ivp(lambda _, y: [y[1], -p.g / p.L1 * np.sin(y[0])], (0, 10), [np.radians(30.0), 0.0], t_eval=t,
                    rtol=1e-12, atol=1e-12, method="DOP853")
    assert np.max(np.abs(r.q[:, 0] - ref.y[0])) < 1e-8
    assert np.all(np.isnan(r.q[:, 2:])) and np.all(np.isnan(r.qd[:, 2:]))
    assert natural_frequencies(p)["in_plane"] == pytest.approx([np.sqrt(p.g / p.L1)])


def _peak_after_transient(p, ratio):
    w_n = natural_frequencies(p)["in_plane"][0]
    period = 2 * np.pi / (ratio * w_n)
    t = np.arange(0, 60, 0.03)
    r = simulate(p, sinusoidal_motion(Excitation(1.0, 0.5, period, period)), np.zeros(4), np.zeros(4), t,
                 with_forces=False)
    return np.degrees(np.max(np.abs(r.q[:, 0])))


def test_resonance_near_the_natural_frequency():
    p = dataclasses.replace(FREE, damping=np.array([0.3, 0.3, 0.05, 0.05]))
    at_resonance, below = _peak_after_transient(p, 1.0), _peak_after_transient(p, 0.6)
    assert at_resonance > 3 * below
