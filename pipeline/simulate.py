"""`python -m pipeline simulate`: the model for the rig in session.toml, from [simulation].

Excitation: [simulation.excitation] (absent: a still platform), or, when a platform log
is given, the log mapped to the camera clock with [alignment] offset_s and drift_ppm
(t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera) as written in session.toml.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.io_utils import write_csv_atomic
from pipeline.model import log_motion, params_from_session, simulate, sinusoidal_motion, still_motion
from pipeline.platform_log import PlatformLog
from pipeline.session import ANGLES, Session

log = logging.getLogger(__name__)

COLUMNS = ("t_s",) + tuple(f"{a}_deg" for a in ANGLES)


def session_motion(session: Session, platform_log: PlatformLog | None = None):
    """The platform motion simulate_session uses (see the module docstring)."""
    if platform_log is not None:
        return log_motion(platform_log, session.alignment.offset_s, session.alignment.drift_ppm)
    excitation = session.simulation.excitation
    return still_motion() if excitation.is_zero else sinusoidal_motion(excitation)


def simulate_session(session: Session, platform_log: PlatformLog | None = None) -> pd.DataFrame:
    """Angles (deg) at t_s = 0, frame_interval_s, ... up to simulation.duration_s.

    Columns t_s, theta1_deg, psi1_deg, theta2_deg, psi2_deg (theta2/psi2 NaN for a single pendulum).
    """
    sim = session.simulation
    n = int(np.floor(sim.duration_s / session.frame_interval_s + 1e-9)) + 1
    t = np.arange(n) * session.frame_interval_s
    params = params_from_session(session)
    result = simulate(params, session_motion(session, platform_log), np.radians(sim.initial_deg),
                      np.radians(sim.initial_rate_deg_s), t, with_forces=False)
    log.info("simulated %s: %.1f s, %s", session.name, t[-1], result.stats)
    return pd.DataFrame(np.column_stack([t, np.degrees(result.q)]), columns=list(COLUMNS))


def write_simulation_csv(frame: pd.DataFrame, path: str | Path) -> None:
    """simulation.csv (contract columns), written atomically."""
    write_csv_atomic(path, frame[list(COLUMNS)])
