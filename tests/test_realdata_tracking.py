"""Detection and tracking on real recordings in ../shared/realdata (skipped when absent)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration import calibrate_camera
from pipeline.session import load_session
from pipeline.track import track_session
from pipeline.track_detect import color_reference, color_score, find_blobs
from realdata_sessions import realdata_path, write_film2_session

# Orange joint markers of the HEVS pendulum, BGR sampled from the frame (a user sets it so too)
HEVS_ORANGE = (15, 66, 190)


def test_hevs_markers_within_3px_of_independent_trackings():
    frame_path = realdata_path("hevs_double_pendulum", "first_frame_3840x2160.png")
    image = cv2.imread(str(frame_path))
    blobs = find_blobs(color_score(image, *color_reference(HEVS_ORANGE)), min_area=50)
    round_blobs = sorted((b for b in blobs if b.elongation < 1.5), key=lambda b: -b.area)[:2]
    found = sorted(((b.u, b.v) for b in round_blobs), key=lambda uv: uv[1])  # m2 (higher) first
    refs = []
    for who in ("Algath", "ffavre13", "rdtjulien"):
        rows = np.genfromtxt(frame_path.parent / f"{who}_tracks_px.csv", delimiter=",", skip_header=4)
        refs.append(rows[0, 2:6])  # frame 0: x1, y1, x2, y2
    ref = np.nanmean(np.array(refs), axis=0)
    m1, m2 = ref[:2], ref[2:]
    assert np.linalg.norm(np.array(found[1]) - m1) < 3.0
    assert np.linalg.norm(np.array(found[0]) - m2) < 3.0


def test_film2_swing_period(tmp_path):
    session = load_session(write_film2_session(tmp_path / "film2"))
    cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
    tracks = track_session(session, cals)
    ball = tracks[tracks.status == "ok"]
    assert len(ball) > 0.95 * 1844  # every decoded frame but a few
    t, u = ball.t_s.to_numpy(), ball.u_px.to_numpy()
    x = u - np.median(u)
    up = np.nonzero((x[:-1] < 0) & (x[1:] >= 0) & (np.diff(t) < 0.05))[0]
    crossings = t[up] - x[up] * (t[up + 1] - t[up]) / (x[up + 1] - x[up])
    # A crossing can fall on an untracked frame: number the cycles, then fit time = T * cycle.
    cycle = np.round((crossings - crossings[0]) / np.median(np.diff(crossings)))
    assert len(crossings) >= 15 and len(np.unique(cycle)) == len(cycle)
    period = np.polyfit(cycle, crossings, 1)[0]
    assert period == pytest.approx(1.600, abs=0.01)
