"""`synthesize`: a whole session to the contract, its truth, clocks and determinism."""

import textwrap

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares

from pipeline.errors import SessionError
from pipeline.platform_log import read_platform_log
from pipeline.session import load_session
from pipeline.synth import load_scenario, synthesize

SCENARIO = """
[session]
name = "tiny"
frame_interval_s = 0.03

[rig]
hook_mass_kg = 20.0
payload_mass_kg = 20.0
main_cable_m = 1.0
link_cable_m = 0.5
suspension_point_m = [1.18, 0.0, 2.21]

[rig.pulleys_m]
C = [1.67, 0.0, 2.30]
J = [0.84, -0.78, 2.15]
Q = [0.84, 0.78, 2.15]

[antiswing]
enabled = true
k_l = 0.5
pretension_n = 5.0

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

[[marker]]
name = "boom_tip"
role = "pivot"
appearance = "bright"
radius_m = 0.03

[simulation]
initial_deg = [10.0, 10.0, 10.0, 10.0]

[simulation.excitation]
roll_amplitude_deg = 5.0
pitch_amplitude_deg = 1.0
roll_period_s = 1.0
pitch_period_s = 0.7

[synth]
seed = 4
duration_s = 0.3
board_poses = 4

[synth.world_board]
origin_m = [0.95, -0.4, 1.1]

[synth.platform_log]
rate_hz = 200.0
offset_s = 1.3
drift_ppm = 2000.0
noise_deg = 0.01

[[synth.camera]]
name = "cam0"
image_size = [320, 240]
focal_px = [280.0, 280.0]
dist = [-0.1, 0.03, 0.0, 0.0, 0.0]
position_m = [1.25, -3.2, 1.45]
look_at_m = [1.2, 0.0, 1.4]
timestamp_jitter_s = 0.001
drop_probability = 0.2

[[synth.camera]]
name = "cam1"
image_size = [320, 240]
focal_px = [300.0, 300.0]
position_m = [3.6, -2.3, 1.7]
look_at_m = [1.2, 0.0, 1.35]
color = "gray"
format = "mp4"
"""


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    scenario = root / "tiny.toml"
    scenario.write_text(SCENARIO)
    return synthesize(scenario, root / "a"), synthesize(scenario, root / "b")


def test_written_session_loads_and_names_its_files(sessions):
    s = load_session(sessions[0])
    assert [c.name for c in s.cameras] == ["cam0", "cam1"]
    cam0, cam1 = s.cameras
    assert cam0.timestamps is not None and cam1.timestamps is None
    assert len(list(cam0.intrinsics_images.glob("*.png"))) == 4 and cam0.extrinsics_image.exists()
    assert s.platform.log.exists() and cam1.source.suffix == ".mp4"
    ts = pd.read_csv(cam0.timestamps)
    frames = sorted(p.name for p in cam0.source.glob("frame_*.png"))
    assert frames == [f"frame_{k:06d}.png" for k in ts["frame"]]
    assert 0 < len(ts) < 11  # 11 frames due, some dropped
    np.testing.assert_allclose(ts["t_s"], ts["frame"] * 0.03, atol=0.004)
    truth = pd.read_csv(sessions[0] / "truth" / "truth.csv")
    assert list(truth.columns) == ["t_s", "theta1_deg", "psi1_deg", "theta2_deg", "psi2_deg"]
    np.testing.assert_allclose(truth["t_s"], np.arange(11) * 0.03)
    np.testing.assert_allclose(truth.iloc[0, 1:], 10.0)


def test_same_seed_gives_the_same_bytes(sessions):
    a, b = sessions
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) > 20
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_platform_log_runs_on_its_own_clock(sessions):
    log = read_platform_log(sessions[0] / "platform.csv")
    assert np.median(np.diff(log.t_s)) == pytest.approx(0.005)

    def residual(p):  # roll = 5 deg sin(2 pi t_camera / 1 s), t_camera = (t_platform - offset) / (1 + drift)
        t_cam = (log.t_s - p[0]) / (1 + p[1] * 1e-6)
        return np.degrees(log.roll) - 5.0 * np.sin(2 * np.pi * t_cam)

    fit = least_squares(residual, [1.2, 0.0], x_scale=[0.1, 1000.0])
    assert fit.x[0] == pytest.approx(1.3, abs=1e-4)
    assert fit.x[1] == pytest.approx(2000.0, abs=30.0)
    assert np.std(fit.fun) == pytest.approx(0.01, rel=0.2)  # the log's noise as given


def test_a_bad_scenario_key_is_a_one_line_error_naming_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.replace('focal_px = [300.0, 300.0]', 'focal_px = [300.0, -1.0]'))
    with pytest.raises(SessionError, match=r"bad\.toml: key 'synth\.camera\[1\]\.focal_px'"):
        load_scenario(bad)
    bad.write_text(SCENARIO.replace("main_cable_m = 1.0\n", ""))
    with pytest.raises(SessionError, match=r"bad\.toml: key 'rig\.main_cable_m'"):
        load_scenario(bad)
    bad.write_text(textwrap.dedent(SCENARIO) + '\n[[camera]]\nname = "x"\n')
    with pytest.raises(SessionError, match="key 'camera'"):
        load_scenario(bad)


def test_twin_renders_a_given_trajectory_through_calibrated_cameras(sessions, tmp_path):
    from calibration.io import load_calibration
    from pipeline.model import still_motion
    from pipeline.synth.twin import render_twin

    session = load_session(sessions[0])
    cals = {c: load_calibration(sessions[0] / "truth" / f"{c}.json") for c in ("cam0", "cam1")}
    t = np.arange(4) * 0.03
    q = np.radians(np.column_stack([10 * np.cos(t), np.zeros(4), np.zeros(4), np.zeros(4)]))
    frames = render_twin(session, cals, t, q, still_motion())
    assert frames["cam0"].shape == (4, 240, 320, 3)
    out = render_twin(session, cals, t, q, still_motion(), out_dir=tmp_path / "twin")
    twin = load_session(out)
    assert [c.calibration.name for c in twin.cameras] == ["cam0.json", "cam1.json"]
    assert len(list((out / "cam1").glob("frame_*.png"))) == 4
