"""The anti-swing device: the tension law's branches, switching, sliding; cross-check."""

import dataclasses

import numpy as np
import pytest

from model_cases import DAMPED, DEVICE, Q0
from pipeline.model import settling_time_s, simulate, sinusoidal_motion, still_motion
from pipeline.model.dynamics import branch_tensions
from pipeline.model.reference import simulate_reference
from pipeline.session import Excitation

G = 0.5 * 20.0 * 9.81  # k_l m1 g of DEVICE


def _law(psid, thd, p=DEVICE):
    """The contract's law evaluated the way the integrator does: the mode from the signs."""
    return np.array(branch_tensions(1 if psid >= 0 else -1, 1 if thd < 0 else 0, psid, thd, p.pack()))


@pytest.mark.parametrize("psid, thd, expect", [
    (0.2, 0.1, [0.0, G * 0.2, 5.0]),     # moving toward Q (+y): pretension on Q, rate term on J
    (-0.2, 0.1, [0.0, 5.0, G * 0.2]),    # moving toward J: the mirror image
    (0.0, 0.0, [0.0, 0.0, 5.0]),         # psi1' = 0 belongs to the >= branch
    (0.1, -0.3, [G * 0.3, G * 0.1, 5.0]),  # C pulls only while theta1' < 0
    (5.0, -9.0, [200.0, 200.0, 5.0]),    # clipped at max_tension_n
])
def test_tension_law_branches_and_limits(psid, thd, expect):
    assert np.allclose(_law(psid, thd), expect)


def test_symmetric_law_keeps_pretension_on_both_cables():
    p = dataclasses.replace(DEVICE, law="symmetric")
    assert np.allclose(_law(0.2, 0.0, p), [0.0, 5.0 + G * 0.2, 5.0])
    assert np.allclose(_law(-0.2, 0.0, p), [0.0, 5.0, 5.0 + G * 0.2])


def test_reported_tensions_follow_the_rates():
    t = np.arange(0, 10, 0.03)
    r = simulate(DEVICE, still_motion(), Q0, np.zeros(4), t)
    qd = r.qd
    expect = np.array([_law(psid, thd) for psid, thd in zip(qd[1:, 1], qd[1:, 0])])
    assert np.allclose(r.tensions[1:], expect, atol=1e-6)
    assert r.stats["events"] > 5  # the switches were located, not stepped over


def test_device_shortens_settling():
    t = np.arange(0, 60, 0.03)
    free = simulate(DAMPED, still_motion(), Q0, np.zeros(4), t, with_forces=False)
    device = simulate(DEVICE, still_motion(), Q0, np.zeros(4), t, with_forces=False)
    ts_free = settling_time_s(t, np.degrees(free.q[:, 0]), band_deg=1.0)
    ts_device = settling_time_s(t, np.degrees(device.q[:, 0]), band_deg=1.0)
    assert np.isnan(ts_free) or ts_device < 0.5 * ts_free
    assert ts_device < 30.0


def test_filippov_sliding_holds_psi1_rate_at_zero():
    """With J and Q swapped the pretension opposes the motion like dry friction: near rest
    both branches push psi1' back to zero and the hook must stick, psi1' exactly 0."""
    p = dataclasses.replace(DEVICE, J_S=DEVICE.Q_S, Q_S=DEVICE.J_S, pretension_n=40.0, k_l=0.05,
                            damping=np.zeros(4))
    t = np.arange(0, 10, 0.01)
    r = simulate(p, still_motion(), np.radians([0.0, 3.0, 0.0, 3.0]), np.zeros(4), t)
    assert r.stats["sliding_entries"] >= 1
    stuck = r.qd[:, 1] == 0.0
    assert stuck[-100:].all()
    assert np.ptp(r.q[-100:, 1]) == 0.0
    # the blended tensions stay within the two branches' values
    assert np.all((r.tensions[stuck, 1:] >= -1e-9) & (r.tensions[stuck, 1:] <= 40.0 + 1e-9))


def test_matches_independent_cartesian_implementation():
    """Excitation + device + damping, 20 s: the constraint-force Newton model in solve_ivp."""
    t = np.arange(0, 20, 0.03)
    motion = sinusoidal_motion(Excitation(9.0, 2.0, 14.8, 6.0))
    r = simulate(DEVICE, motion, Q0, np.zeros(4), t)
    q_ref = simulate_reference(DEVICE, motion, Q0, np.zeros(4), t, rtol=1e-9, atol=1e-9)
    assert r.stats["events"] > 10
    assert np.max(np.abs(np.degrees(r.q - q_ref))) < 0.01
