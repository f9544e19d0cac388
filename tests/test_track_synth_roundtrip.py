"""Round trip through the project's renderer: synthesize -> calibrate -> track -> truth."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from calibration import calibrate_camera, load_calibration
from pipeline.model.geometry import rig_points
from pipeline.session import load_session
from pipeline.synth import synthesize
from pipeline.track import track_session

SCENARIO = """
[session]
name = "roundtrip"
frame_interval_s = 0.03
[rig]
hook_mass_kg = 20.0
payload_mass_kg = 20.0
main_cable_m = 1.0
link_cable_m = 0.5
suspension_point_m = [1.18, 0.0, 2.21]
[calibration.board]
inner_corners = [9, 6]
square_m = 0.06
[[marker]]
name = "hook"
role = "hook"
bgr = [40, 40, 210]
radius_m = 0.05
[[marker]]
name = "payload"
role = "payload"
bgr = [210, 90, 30]
radius_m = 0.05
[simulation]
initial_deg = [12.0, 6.0, 15.0, 8.0]
[synth]
seed = 11
duration_s = 0.75
board_poses = 8
[synth.world_board]
origin_m = [0.95, -0.4, 1.1]
[[synth.camera]]
name = "cam0"
image_size = [320, 240]
focal_px = [280.0, 280.0]
dist = [-0.1, 0.03, 0.0, 0.0, 0.0]
position_m = [1.25, -3.2, 1.45]
look_at_m = [1.2, 0.0, 1.4]
"""


@pytest.fixture(scope="module")
def roundtrip(tmp_path_factory):
    root = tmp_path_factory.mktemp("rt")
    (root / "s.toml").write_text(SCENARIO)
    folder = synthesize(root / "s.toml", root / "session")
    session = load_session(folder)
    cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
    return folder, session, cals, track_session(session, cals)


def test_calibration_close_to_truth(roundtrip):
    folder, _, cals, _ = roundtrip
    true = load_calibration(folder / "truth" / "cam0.json")
    # 8 views of a 320 x 240 camera; SB corners alone gave fx 1.3 % high (their error is
    # correlated within a view), the saddle fit gives < 0.05 %: see docs/calibration.md
    np.testing.assert_allclose(np.diag(cals["cam0"].K)[:2], np.diag(true.K)[:2], rtol=0.003)
    np.testing.assert_allclose(cals["cam0"].centre_W, true.centre_W, atol=0.04)


def test_tracked_centres_match_true_projections(roundtrip):
    folder, session, _, tracks = roundtrip
    true = load_calibration(folder / "truth" / "cam0.json")
    truth = pd.read_csv(folder / "truth" / "truth.csv")
    q = np.radians(truth[["theta1_deg", "psi1_deg", "theta2_deg", "psi2_deg"]].to_numpy())
    M, K = rig_points(session.rig.suspension_point_m, q, 1.0, 0.5)
    for name, pts in (("hook", M), ("payload", K)):
        rows = tracks[tracks.marker == name]
        assert (rows.status == "ok").mean() > 0.9
        ok = rows[rows.status == "ok"]
        expected = pd.DataFrame(true.project(pts), columns=["u", "v"]).assign(t_s=truth.t_s.round(6))
        joined = ok.assign(t_s=ok.t_s.round(6)).merge(expected, on="t_s")
        assert len(joined) >= 0.9 * len(ok)
        err = np.hypot(joined.u_px - joined.u, joined.v_px - joined.v)
        # the perspective image of a sphere is shifted outward from the projected centre
        assert np.median(err) < 0.5 and err.max() < 1.0
