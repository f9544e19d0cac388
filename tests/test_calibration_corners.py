"""Corner accuracy against exact truth, and the ChArUco path (OpenCV 5 CharucoDetector).

Boards are rendered here by a supersampled homography warp written for these tests (not
pipeline.synth), then blurred, noised and JPEG-compressed like a real camera's images.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.boards import charuco_board, detect_board
from calibration.corners import refine_saddle
from calibration.intrinsics import calibrate_intrinsics
from pipeline.session import Board

K = np.array([[600.0, 0, 323.4], [0, 600.0, 237.8], [0, 0, 1]])
SIZE = (640, 480)
CHESS = Board(inner_corners=(9, 6), square_m=0.025)
CHARUCO = Board(type="charuco", inner_corners=(7, 5), square_m=0.03, marker_m=0.022, dictionary="DICT_5X5_100")
# (rvec, tvec) of the texture's top-left: near and frontal, far (squares ~12 px), oblique (55 degrees), far and oblique
POSES = [((0.1, -0.2, 0.05), (-0.1, -0.06, 0.45)), ((0.2, 0.3, -0.3), (-0.05, 0.0, 1.1)),
         ((0.96, 0.1, 0.2), (-0.1, -0.02, 0.5)), ((-0.3, 0.85, 0.4), (0.02, -0.05, 0.95))]


def _camera_image(texture: np.ndarray, metres_per_px: float, rvec, tvec, rng, ss: int = 4) -> np.ndarray:
    """The texture (board plane, pixel (x, y) centred at ((x + 0.5) m, (y + 0.5) m)) seen
    through K at pose (rvec, tvec): ss x ss supersampled, blurred, noised, JPEG at 85."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    to_tex = np.array([[metres_per_px, 0, 0.5 * metres_per_px], [0, metres_per_px, 0.5 * metres_per_px], [0, 0, 1]])
    to_ss = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])  # camera px -> sub-sample px
    H = to_ss @ K @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ to_tex
    big = cv2.warpPerspective(texture.astype(np.float32), H, (SIZE[0] * ss, SIZE[1] * ss),
                              flags=cv2.INTER_LINEAR, borderValue=90.0)
    img = cv2.GaussianBlur(cv2.resize(big, SIZE, interpolation=cv2.INTER_AREA), (0, 0), 0.8)
    img = np.clip(np.rint(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)
    return cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1], cv2.IMREAD_GRAYSCALE)


def _chessboard_texture(px: int = 40) -> np.ndarray:
    """Board plane from one square before corner (0, 0): square (a, b) black when a + b is even."""
    cols, rows = CHESS.inner_corners
    b, a = np.mgrid[0:(rows + 3) * px, 0:(cols + 3) * px] // px - 2  # one white square of margin
    inside = (a >= -1) & (a <= cols - 1) & (b >= -1) & (b <= rows - 1)
    return np.where(inside & ((a + b) % 2 == 0), 30, 210).astype(np.uint8)


def _truth(obj: np.ndarray, rvec, tvec) -> np.ndarray:
    return cv2.projectPoints(obj, np.asarray(rvec, float), np.asarray(tvec, float), K, np.zeros(5))[0].reshape(-1, 2)


@pytest.fixture(scope="module")
def chess_views():
    rng = np.random.default_rng(5)
    px = 40
    obj = np.zeros((54, 3))
    obj[:, :2] = (np.mgrid[0:9, 0:6].T.reshape(-1, 2) + 2) * CHESS.square_m  # texture frame origin
    views = []
    for rvec, tvec in POSES:
        img = _camera_image(_chessboard_texture(px), CHESS.square_m / px, rvec, tvec, rng)
        views.append((img, _truth(obj, rvec, tvec)))
    return views


def test_saddle_corners_beat_sb_against_truth(chess_views):
    sb_err, saddle_err = [], []
    for img, truth in chess_views:
        found, sb = cv2.findChessboardCornersSB(img, (9, 6), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
                                                | cv2.CALIB_CB_EXHAUSTIVE)
        assert found
        uv, idx = detect_board(img, CHESS)  # SB + canonical order + saddle fit
        np.testing.assert_array_equal(idx, np.arange(54))
        saddle_err.append(uv - truth)
        sb = sb.reshape(-1, 2)
        sb_err.append((sb if np.abs(sb - truth).max() < 3 else sb[::-1]) - truth)
    rms = [float(np.sqrt(np.mean(np.sum(np.concatenate(e) ** 2, 1)))) for e in (sb_err, saddle_err)]
    assert rms[1] < 0.08 and rms[1] < 0.6 * rms[0], rms


def test_failed_fit_keeps_the_input_corner():
    corners = np.array([[50.0 + 20 * i, 40.0 + 20 * j] for j in range(6) for i in range(9)])
    out = refine_saddle(np.full((240, 320), 128, np.uint8), corners, 9, 6)
    np.testing.assert_array_equal(out, corners)


def _charuco_views(rng, legacy=False):
    """Views of a 7 x 5 inner-corner ChArUco board: images and the true corners (35, 2) by id.

    ``legacy``: the board as OpenCV < 4.6 printed it (6 square rows, so the layouts differ).
    """
    cols, rows = CHARUCO.inner_corners
    px = 60
    texture = charuco_board(CHARUCO, legacy).generateImage(((cols + 1) * px, (rows + 1) * px), marginSize=0)
    obj = np.asarray(charuco_board(CHARUCO, legacy).getChessboardCorners(), float)
    views = []
    for k in range(7):
        rvec = np.array([0.35 * np.cos(k), 0.35 * np.sin(k), 0.2 * (k % 3 - 1)])
        tvec = np.array([-0.12 + 0.02 * (k % 3), -0.09 + 0.015 * (k % 2), 0.55 + 0.05 * k])
        views.append((_camera_image(texture, CHARUCO.square_m / px, rvec, tvec, rng), _truth(obj, rvec, tvec)))
    return views


@pytest.mark.parametrize("legacy", [False, True])
def test_charuco_corners_and_ids_match_truth(legacy):
    img, truth = _charuco_views(np.random.default_rng(2), legacy)[0]
    if legacy:  # the current layout alone finds no board in it: the fallback is what finds it
        assert cv2.aruco.CharucoDetector(charuco_board(CHARUCO)).detectBoard(img)[1] is None
    uv, ids = detect_board(img, CHARUCO)
    assert len(ids) == 35 and len(set(ids.tolist())) == 35
    assert np.abs(uv - truth[ids]).max() < 0.5


def test_charuco_calibration_recovers_focal_length(tmp_path):
    for n, (img, _) in enumerate(_charuco_views(np.random.default_rng(4))):
        cv2.imwrite(str(tmp_path / f"c{n}.png"), img)
    result = calibrate_intrinsics(tmp_path, CHARUCO, "cam0")
    assert len(result.views) == 7 and result.rms_px < 0.3
    np.testing.assert_allclose([result.K[0, 0], result.K[1, 1]], [600.0, 600.0], rtol=0.01)
