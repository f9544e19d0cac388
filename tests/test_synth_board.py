"""Rendered calibration boards: OpenCV recovers the true intrinsics; the contract's corner convention."""

import cv2
import numpy as np

from pipeline.session import Board
from pipeline.synth.board import board_points, calibration_poses, render_board, world_board_pose
from pipeline.synth.camera import look_at_calibration
from pipeline.synth.render import CameraView, Imaging

BOARD = Board(inner_corners=(9, 6), square_m=0.025)


def _cal():
    return look_at_calibration("c", (480, 360), (456.0, 457.8), (241.3, 178.2), (-0.15, 0.05, 0.001, -0.0005, 0.0),
                               (1.2, -3.0, 1.5), (1.2, 0.0, 1.5))


def test_calibrating_rendered_boards_recovers_the_true_intrinsics():
    cal = _cal()
    imaging = Imaging()
    view = CameraView.build(cal, imaging, 5)
    rng = np.random.default_rng(7)
    obj = board_points(BOARD).astype(np.float32)
    objects, images = [], []
    for rvec, tvec in calibration_poses(view, BOARD, 20, rng):
        gray = cv2.cvtColor(render_board(view, BOARD, rvec, tvec, imaging, rng), cv2.COLOR_BGR2GRAY)
        found, corners = cv2.findChessboardCornersSB(gray, BOARD.inner_corners,
                                                     flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        assert found
        objects.append(obj)
        images.append(cv2.cornerSubPix(gray, corners, (4, 4), (-1, -1), (3, 50, 1e-4)))
    rms, K, dist, _, _ = cv2.calibrateCamera(objects, images, cal.image_size, None, None)
    assert rms < 0.2
    np.testing.assert_allclose([K[0, 0], K[1, 1]], [cal.K[0, 0], cal.K[1, 1]], rtol=0.005)
    np.testing.assert_allclose(K[:2, 2], cal.K[:2, 2], atol=1.0)


def test_corner_zero_has_a_black_diagonal_square_and_the_face_looks_at_the_camera():
    cal = _cal()
    clean = Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, vignetting=0.0)
    view = CameraView.build(cal, clean, 5)
    board = Board(inner_corners=(9, 6), square_m=0.06)
    # the contract's example pose: columns along +x, rows down (-z); seen from -y
    rvec, tvec = world_board_pose(view, [0.9, -0.5, 1.8], np.array([1.0, 0, 0]), np.array([0, 0, -1.0]))
    img = cv2.cvtColor(render_board(view, board, rvec, tvec, clean, np.random.default_rng(0)), cv2.COLOR_BGR2GRAY)
    s = board.square_m
    probes = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [8.5, 5.5, 0], [7.5, 5.5, 0]]) * s
    uv, _ = cv2.projectPoints(probes, rvec, tvec, cal.K, cal.dist)
    values = [img[int(round(v)), int(round(u))] for u, v in uv.reshape(-1, 2)]
    assert values[0] < 60 and values[1] > 150  # outside corner (0, 0): black; its neighbour white
    assert values[2] > 150 and values[3] < 60  # outside the last corner: white (9 x 6 inner corners)
    # corner (0, 0) is the world origin given, and corner columns run along +x in the image (camera at -y)
    corners, _ = cv2.projectPoints(board_points(board), rvec, tvec, cal.K, cal.dist)
    corners = corners.reshape(-1, 2)
    np.testing.assert_allclose(corners[0], cal.project(np.array([[0.9, -0.5, 1.8]]))[0], atol=1e-6)
    assert corners[1, 0] > corners[0, 0] and corners[9, 1] > corners[0, 1]


def test_a_far_tilted_board_renders_without_a_corner_error_field():
    """Edge-coverage quantisation must not leave a smooth error field over a small board (it tilts the pose).

    Sweep 3's s8 camera: a face-on board 86 px wide, its edges nearly along the pixel rows,
    the worst case (at 4 x 4 samples per edge pixel: 0.09 px rms, a 0.04 px field).
    """
    from calibration.boards import detect_board
    cal = look_at_calibration("c", (640, 480), (560.0, 560.0), (322.4, 238.1), (-0.12, 0.06, 0.0004, -0.0003, 0.0),
                              (1.25, -5.6, 2.0), (1.2, 0.0, 2.0))
    clean = Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, vignetting=0.0)
    view = CameraView.build(cal, clean, 5)
    board = Board(inner_corners=(9, 6), square_m=0.1)
    rvec, tvec = world_board_pose(view, [0.7, -0.4, 1.7], np.array([1.0, 0, 0]), np.array([0, 0, -1.0]))
    uv, ids = detect_board(render_board(view, board, rvec, tvec, clean, np.random.default_rng(0)), board)
    truth, _ = cv2.projectPoints(board_points(board)[ids], rvec, tvec, cal.K, cal.dist)
    err = uv - truth.reshape(-1, 2)
    design = np.c_[np.ones(len(uv)), uv - uv.mean(0)]
    field = design[:, 1:] @ np.linalg.lstsq(design, err, rcond=None)[0][1:]  # the affine part over the board
    assert np.sqrt(np.mean(err**2)) < 0.04 and np.sqrt(np.mean(field**2)) < 0.015
