"""rig_rhs(t, x, u, params), the python-control style interface, agrees with simulate()."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from pipeline.model import ModelParams, rig_rhs, simulate, sinusoidal_motion
from pipeline.session import Excitation


def test_rhs_integrated_by_scipy_matches_simulate():
    params = ModelParams(m1=20.0, L1=1.0, A_S=np.array([1.18, 0.0, 2.21]), m2=20.0, L2=0.5,
                         damping=np.array([0.3, 0.3, 0.05, 0.05]))
    motion = sinusoidal_motion(Excitation(9.0, 2.0, 14.8, 6.0))
    x0 = np.radians([10.0, 5.0, 8.0, -4.0, 0, 0, 0, 0])
    t = np.linspace(0.0, 3.0, 101)
    ref = solve_ivp(rig_rhs, (0.0, 3.0), x0, t_eval=t, args=(motion, params), rtol=1e-10, atol=1e-10)
    sim = simulate(params, motion, x0[:4], x0[4:], t, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.degrees(ref.y[:4].T), np.degrees(sim.q), atol=1e-5)
    assert np.degrees(np.abs(sim.q).max()) > 5.0  # the check is on a real swing
