"""Reconstruction on the real film2_vga.mp4 one-pendulum video (skipped when ../shared/realdata is absent)."""

from __future__ import annotations

import numpy as np

from calibration import calibrate_camera
from pipeline.reconstruct import reconstruct
from pipeline.session import load_session
from pipeline.track import track_session
from realdata_sessions import write_film2_session


def swing_period(t: np.ndarray, theta: np.ndarray) -> float:
    """Period (s) from the upward zero crossings of theta (N,) about its median at times t (N,):
    crossings interpolated linearly, numbered by cycle, then time = t0 + T * cycle by least squares."""
    x = theta - np.median(theta)
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    crossings = t[up] - x[up] * (t[up + 1] - t[up]) / (x[up + 1] - x[up])
    cycle = np.round((crossings - crossings[0]) / np.median(np.diff(crossings)))
    assert len(crossings) >= 15 and len(np.unique(cycle)) == len(cycle)
    return float(np.polyfit(cycle, crossings, 1)[0])


def test_film2_period_from_reconstructed_theta1(tmp_path):
    session = load_session(write_film2_session(tmp_path / "film2"))
    cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
    rec = reconstruct(session, track_session(session, cals), cals)
    a = rec.angles
    assert (a["status"] == "measured").mean() > 0.6  # measured 0.65: see docs/reconstruction.md
    assert a["theta2_deg"].isna().all()
    ok = np.isfinite(a["theta1_deg"].to_numpy())
    assert abs(swing_period(a["t_s"].to_numpy()[ok], a["theta1_deg"].to_numpy()[ok]) - 1.600) <= 0.01
