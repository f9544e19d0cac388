"""calibrate_camera: intrinsics from board images, world pose, quality report, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import calibration.intrinsics as intr
import synthetic_scenes as ss
from calibration import calibrate_camera, save_calibration
from pipeline.errors import DataError
from pipeline.session import load_session

K = np.array([[420.0, 0, 322.0], [0, 418.0, 236.0], [0, 0, 1]])
SIZE = (640, 480)
# World board: origin and axes as in the contract's example, camera 0.35 m in front of it.
ORIGIN, X_AXIS, Y_AXIS = np.array([0.5, -1.0, 0.2]), np.array([1.0, 0, 0]), np.array([0, 0, -1.0])

TOML = """
[session]
name = "calib"
[rig]
hook_mass_kg = 1.0
main_cable_m = 1.0
suspension_point_m = [0.0, 0.0, 2.0]
[calibration.board]
inner_corners = [9, 6]
square_m = 0.025
[[camera]]
name = "cam0"
source = "cam0"
intrinsics_images = "calib/cam0/"
extrinsics_image = "calib/world.png"
board_origin_m = [0.5, -1.0, 0.2]
board_x_axis = [1.0, 0.0, 0.0]
board_y_axis = [0.0, 0.0, -1.0]
{extra}
[[marker]]
name = "hook"
role = "hook"
bgr = [40, 40, 200]
radius_m = 0.05
"""

# World -> camera of the true camera: it looks along +y from y = -1.6 (board plane y = -1).
R_TRUE = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
C_TRUE = np.array([0.6, -1.35, 0.14])


def _world_view(rng):
    """Board at its world pose seen by the true camera: its pose in camera coordinates."""
    R_board = R_TRUE @ np.column_stack([X_AXIS, Y_AXIS, np.cross(X_AXIS, Y_AXIS)])
    t_board = R_TRUE @ (ORIGIN - C_TRUE)
    return ss.board_view(K, cv2.Rodrigues(R_board)[0].ravel(), t_board, 9, 6, 0.025, SIZE, rng)[0]


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("calib")
    rng = np.random.default_rng(7)
    (folder / "calib" / "cam0").mkdir(parents=True)
    for n, (rvec, tvec) in enumerate(ss.random_board_poses(9, rng, distance=0.45)):
        img, _ = ss.board_view(K, rvec, tvec, 9, 6, 0.025, SIZE, rng)
        cv2.imwrite(str(folder / "calib" / "cam0" / f"view{n:02d}.png"), img)
    cv2.imwrite(str(folder / "calib" / "cam0" / "blank.png"), np.full(SIZE[::-1], 140, np.uint8))
    cv2.imwrite(str(folder / "calib" / "world.png"), _world_view(rng))
    (folder / "session.toml").write_text(TOML.format(extra=""))
    return folder


@pytest.fixture(scope="module")
def calibrated(session_dir):
    session = load_session(session_dir)
    return calibrate_camera(session, session.cameras[0])


def test_intrinsics_recovered(calibrated):
    np.testing.assert_allclose(np.diag(calibrated.K)[:2], [420.0, 418.0], rtol=5e-3)
    np.testing.assert_allclose(calibrated.K[:2, 2], [322.0, 236.0], atol=3.0)
    assert calibrated.rms_px < 0.5
    assert calibrated.image_size == SIZE


def test_world_pose_recovered(calibrated):
    np.testing.assert_allclose(calibrated.centre_W, C_TRUE, atol=0.01)
    np.testing.assert_allclose(calibrated.R, R_TRUE, atol=0.02)  # ~1 degree
    uv = calibrated.project(ORIGIN)[0]
    R_board = R_TRUE @ np.column_stack([X_AXIS, Y_AXIS, np.cross(X_AXIS, Y_AXIS)])
    expected = cv2.projectPoints(np.zeros((1, 3)), cv2.Rodrigues(R_board)[0], R_TRUE @ (ORIGIN - C_TRUE),
                                 K, np.zeros(5))[0].ravel()
    assert np.linalg.norm(uv - expected) < 1.0


def test_quality_report(calibrated, tmp_path):
    q = calibrated.extra["quality"]
    assert q["images_used"] == 9 and len(q["per_image_px"]) == 9
    assert [r["reason"] for r in q["rejected"]] == ["board not found"]
    assert q["rejected"][0]["image"].endswith("blank.png")
    assert set(q["std"]) >= {"fx", "fy", "cx", "cy"} and 0 < q["std"]["fx"] < 5
    assert 0 < q["coverage"] <= 1 and q["extrinsics_rms_px"] < 0.5
    save_calibration(calibrated, tmp_path / "cam0.json")
    data = json.loads((tmp_path / "cam0.json").read_text())
    assert {"camera", "image_size", "K", "dist", "rvec", "tvec", "rms_px", "quality"} <= set(data)


def test_outlier_view_rejected(session_dir, monkeypatch):
    """A view whose corners were moved by a few px (a bad detection) is dropped with a reason."""
    session = load_session(session_dir)
    views, _, size = intr.detect_views(intr.list_images(session_dir / "calib" / "cam0"), session.board)
    rng = np.random.default_rng(0)
    views[2].image_points = views[2].image_points + rng.normal(0, 3.0, views[2].image_points.shape)
    bad = str(views[2].path)
    monkeypatch.setattr(intr, "detect_views", lambda paths, board: (views, [], size))
    result = intr.calibrate_intrinsics(session_dir / "calib" / "cam0", session.board, "cam0")
    assert len(result.views) == 8
    assert result.rejected[0]["image"] == bad
    assert "outlier" in result.rejected[0]["reason"]
    assert result.rms_px < 0.5


def test_calibration_json_wins(session_dir, calibrated, tmp_path):
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "calib").mkdir()
    save_calibration(calibrated, folder / "calib" / "given.json")
    (folder / "session.toml").write_text(TOML.format(extra='calibration = "calib/given.json"'))
    session = load_session(folder)  # its board images do not exist: the JSON must be used
    cal = calibrate_camera(session, session.cameras[0])
    np.testing.assert_allclose(cal.K, calibrated.K)


def test_too_few_images_is_a_data_error(tmp_path):
    (tmp_path / "calib" / "cam0").mkdir(parents=True)
    rng = np.random.default_rng(1)
    for n, (rvec, tvec) in enumerate(ss.random_board_poses(3, rng, distance=0.45)):
        cv2.imwrite(str(tmp_path / "calib" / "cam0" / f"v{n}.png"), ss.board_view(K, rvec, tvec, 9, 6, 0.025, SIZE)[0])
    cv2.imwrite(str(tmp_path / "calib" / "cam0" / "blank.png"), np.full(SIZE[::-1], 140, np.uint8))
    (tmp_path / "session.toml").write_text(TOML.format(extra=""))
    session = load_session(tmp_path)
    with pytest.raises(DataError, match=r"camera 'cam0': only 3 usable board images of 4 in .*calib[/\\]cam0"
                                        r".*need at least 5; board not found: 1"):
        calibrate_camera(session, session.cameras[0])


def test_missing_calibration_file_is_a_data_error(tmp_path):
    (tmp_path / "session.toml").write_text(TOML.format(extra='calibration = "calib/none.json"')
                                           .replace('intrinsics_images = "calib/cam0/"\n', ""))
    session = load_session(tmp_path)
    with pytest.raises(DataError, match="none.json"):
        calibrate_camera(session, session.cameras[0])


def test_calibration_json_lens_models():
    """dist: the contract's 5 numbers; 4 (k3 = 0); OpenCV's longer models (here rational, 8) kept
    whole, so the projection is OpenCV's; any other length is a one-line error naming the key."""
    from calibration.io import calibration_from_json
    base = {"K": K.tolist(), "rvec": [0.1, -0.2, 0.05], "tvec": [0.0, 0.1, 2.0], "image_size": list(SIZE)}
    rational = [0.1, -0.05, 0.001, -0.002, 0.01, 0.2, -0.1, 0.03]
    cal = calibration_from_json({**base, "dist": rational}, "cam0.json")
    pts = np.array([[0.3, -0.2, 0.1], [-0.4, 0.3, -0.2]])
    uv = cv2.projectPoints(pts.reshape(-1, 1, 3), np.array(base["rvec"]), np.array(base["tvec"]), K,
                           np.array(rational))[0].reshape(-1, 2)
    np.testing.assert_allclose(cal.project(pts), uv, atol=1e-9)
    assert cal.to_json()["dist"] == rational
    assert calibration_from_json({**base, "dist": [0.1, 0.2, 0, 0]}).dist.tolist() == [0.1, 0.2, 0, 0, 0]
    assert len(calibration_from_json({**base, "dist": [0.1] * 5 + [0.0] * 3}).dist) == 5  # zero extras: 5
    with pytest.raises(DataError, match=r"cam0.json: key 'dist' has 6 numbers"):
        calibration_from_json({**base, "dist": [0.1] * 6}, "cam0.json")


def test_calibration_json_without_rms_is_written_as_null(tmp_path):
    """No rms_px in the file: the written calibration says unknown (null), never a made-up number."""
    from calibration.io import calibration_from_json
    cal = calibration_from_json({"K": K.tolist(), "dist": [0.0] * 5, "rvec": [0.1, -0.2, 0.05],
                                 "tvec": [0.0, 0.1, 2.0], "image_size": list(SIZE)}, "cam0.json")
    save_calibration(cal, tmp_path / "cam0.json")
    assert json.loads((tmp_path / "cam0.json").read_text())["rms_px"] is None
