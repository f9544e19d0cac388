"""Board detection: corners where they are, in the contract's (0, 0)-is-black order."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import synthetic_scenes as ss
from calibration.boards import board_points, detect_board, world_board_points
from pipeline.session import Board

K = np.array([[400.0, 0, 319.5], [0, 400.0, 239.5], [0, 0, 1]])
BOARD = Board(inner_corners=(9, 6), square_m=0.025)


@pytest.fixture(scope="module")
def view():
    rng = np.random.default_rng(3)
    rvec, tvec = ss.random_board_poses(1, rng)[0]
    return ss.board_view(K, rvec, tvec, 9, 6, 0.025, (640, 480), rng)


def test_board_points_follow_column_then_row():
    p = board_points(BOARD)
    assert p.shape == (54, 3)
    np.testing.assert_allclose(p[1], [0.025, 0, 0])  # index 1 = column 1, row 0
    np.testing.assert_allclose(p[9], [0, 0.025, 0])  # index 9 = column 0, row 1


def test_world_points_use_origin_and_axes():
    w = world_board_points(BOARD, [1.0, 2.0, 3.0], [0, 2.0, 0], [0, 0, -1.0])
    np.testing.assert_allclose(w[0], [1, 2, 3])
    np.testing.assert_allclose(w[10], [1, 2.025, 2.975])  # column 1, row 1; axis normalised


@pytest.mark.parametrize("rotation", [None, cv2.ROTATE_180, cv2.ROTATE_90_CLOCKWISE])
def test_corners_in_contract_order_whatever_the_view(view, rotation):
    img, truth = view
    if rotation == cv2.ROTATE_180:
        img, truth = cv2.rotate(img, rotation), np.array([639.0, 479.0]) - truth
    elif rotation == cv2.ROTATE_90_CLOCKWISE:  # (u, v) -> (479 - v, u)
        img, truth = cv2.rotate(img, rotation), np.stack([479.0 - truth[:, 1], truth[:, 0]], -1)
    uv, idx = detect_board(img, BOARD)
    np.testing.assert_array_equal(idx, np.arange(54))
    assert np.abs(uv - truth).max() < 0.6


def test_sixteen_bit_and_colour_images_detect_alike(view):
    img, truth = view
    for variant in (img.astype(np.uint16) * 257, cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)):
        uv, _ = detect_board(variant, BOARD)
        assert np.abs(uv - truth).max() < 0.6


def test_no_board_gives_none():
    assert detect_board(np.full((240, 320), 128, np.uint8), BOARD) is None
