"""Shared fixtures: the contract's example session, and the location of ../shared/realdata."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REALDATA = SHARED / "realdata"

# The contract's example session.toml, kept here so the tests do not need ../shared.
EXAMPLE_TOML = '''
[session]
name = "sea5_kl05_run03"
frame_interval_s = 0.03
notes = "free text"

[rig]
hook_mass_kg = 20.0
payload_mass_kg = 20.0
main_cable_m = 1.0
link_cable_m = 0.5
suspension_point_m = [1.18, 0.0, 2.21]
gravity_m_s2 = 9.81

[rig.damping]
theta1_n_m_s = 0.3
psi1_n_m_s = 0.3
theta2_n_m_s = 0.05
psi2_n_m_s = 0.05

[rig.pulleys_m]
C = [1.67, 0.0, 2.30]
J = [0.84, -0.78, 2.15]
Q = [0.84, 0.78, 2.15]

[antiswing]
enabled = true
k_l = 0.5
pretension_n = 5.0
max_tension_n = 200.0

[platform]
log = "platform.csv"
clock = "platform"

[alignment]
method = "auto"
offset_s = 0.0
drift_ppm = 0.0
search_s = 20.0

[calibration.board]
type = "chessboard"
inner_corners = [9, 6]
square_m = 0.025

[[camera]]
name = "cam0"
source = "cam0"
timestamps = "cam0/timestamps.csv"
exposure_s = 0.003
calibration = "calib/cam0.json"
intrinsics_images = "calib/cam0/"
extrinsics_image = "calib/cam0_world.png"
board_origin_m = [0.5, -1.0, 0.2]
board_x_axis = [1.0, 0.0, 0.0]
board_y_axis = [0.0, 0.0, -1.0]

[[marker]]
name = "hook"
role = "hook"
appearance = "color"
bgr = [40, 40, 200]
radius_m = 0.05

[[marker]]
name = "payload"
role = "payload"
appearance = "color"
bgr = [200, 60, 40]
radius_m = 0.06

[[marker]]
name = "boom_tip"
role = "pivot"
appearance = "color"
bgr = [40, 200, 220]
radius_m = 0.03

[simulation]
initial_deg = [10.0, 10.0, 10.0, 10.0]
initial_rate_deg_s = [0.0, 0.0, 0.0, 0.0]
duration_s = 60.0

[simulation.excitation]
sea_state = 5

[fit]
free = ["damping", "k_l", "initial_state"]
window_s = [0.0, 60.0]
'''


@pytest.fixture
def example_toml() -> str:
    return EXAMPLE_TOML


@pytest.fixture
def write_session(tmp_path):
    """Write a session.toml (text) into a fresh folder and return the folder."""

    def _write(text: str = EXAMPLE_TOML, name: str = "session") -> Path:
        folder = tmp_path / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "session.toml").write_text(text)
        return folder

    return _write


def replace_line(text: str, pattern: str, new: str) -> str:
    """Replace the first line matching ``pattern`` (regex) with ``new`` (may be empty)."""
    out, n = re.subn(rf"(?m)^{pattern}.*$", new, text, count=1)
    assert n == 1, pattern
    return out


@pytest.fixture
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip("../shared/realdata is absent")
    return REALDATA
