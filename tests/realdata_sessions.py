"""Sessions made around real recordings in ../shared/realdata (which may be absent).

The real material has no licence to copy, so these helpers write only a session.toml
and an approximate calibration into a temporary folder; the session's ``source`` is the
absolute path of the video in ../shared/realdata.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.io import CameraCalibration, save_calibration

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
FILM2 = REALDATA / "single_pendulum_videos" / "bartekpacia_film2_vga.mp4"
FILM2_FPS = 59.985  # the container's rate (README); OpenCV decodes 1844 of the 2057 frames it claims
FILM2_L_EFF_M = 0.636  # g (T / 2 pi)^2 for T = 1.600 s

# Approximate fronto-parallel camera for film2 (550 x 310): the ball (about 55 mm) spans
# about 55 px, so 1000 px/m at an assumed 1 m; the ball hangs at rest near (264, 112) px.
_FILM2_F_PX, _FILM2_DEPTH_M = 1000.0, 1.0
_FILM2_REST_PX = (264.0, 112.0)
_FILM2_A_W = (0.0, 0.0, 1.0)


def realdata_path(*parts: str) -> Path:
    """A file under ../shared/realdata, or skip the test when it is absent."""
    path = REALDATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared/realdata is not in this clone)")
    return path


def film2_calibration() -> CameraCalibration:
    """Camera looking along +y (image u = world x, v = -world z), 1 m from the swing plane."""
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    K = np.array([[_FILM2_F_PX, 0, 274.5], [0, _FILM2_F_PX, 154.5], [0, 0, 1]])
    rest_z = _FILM2_A_W[2] - FILM2_L_EFF_M
    scale = _FILM2_DEPTH_M / _FILM2_F_PX  # m per px in the swing plane
    centre = np.array([_FILM2_A_W[0] - (_FILM2_REST_PX[0] - K[0, 2]) * scale, _FILM2_A_W[1] - _FILM2_DEPTH_M,
                       rest_z + (_FILM2_REST_PX[1] - K[1, 2]) * scale])
    return CameraCalibration(camera="cam0", image_size=(550, 310), K=K, dist=np.zeros(5),
                             rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ centre, rms_px=float("nan"),
                             extra={"quality": {"source": "approximate fronto-parallel guess (tests)"}})


def write_film2_session(folder: Path) -> Path:
    """A one-pendulum session around film2_vga.mp4 (blue lower half of the ball as the hook marker)."""
    video = realdata_path("single_pendulum_videos", FILM2.name)
    folder.mkdir(parents=True, exist_ok=True)
    save_calibration(film2_calibration(), folder / "calib" / "cam0.json")
    (folder / "session.toml").write_text(f"""
[session]
name = "film2_single_pendulum"
frame_interval_s = {1.0 / FILM2_FPS!r}
notes = "bartekpacia/pendulum film2_vga.mp4; approximate calibration"

[rig]
hook_mass_kg = 0.05
main_cable_m = {FILM2_L_EFF_M}
suspension_point_m = [{_FILM2_A_W[0]}, {_FILM2_A_W[1]}, {_FILM2_A_W[2]}]

[[camera]]
name = "cam0"
source = "{video.as_posix()}"
calibration = "calib/cam0.json"

[[marker]]
name = "ball"
role = "hook"
appearance = "color"
bgr = [81, 55, 30]
radius_m = 0.024
""")
    return folder
