"""Calibration on real photographs: OpenCV's left chessboard views (copied, Apache-2.0/BSD)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.intrinsics import calibrate_intrinsics
from pipeline.session import Board

DATA = Path(__file__).resolve().parent / "data" / "opencv_chessboard"


@pytest.fixture(scope="module")
def published():
    fs = cv2.FileStorage(str(DATA / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    return fs.getNode("camera_matrix").mat(), fs.getNode("avg_reprojection_error").real()


@pytest.fixture(scope="module")
def result():
    return calibrate_intrinsics(DATA / "left*.jpg", Board(inner_corners=(9, 6), square_m=0.025), "left")


def test_all_thirteen_views_used_with_low_rms(result, published):
    assert len(result.views) == 13 and not result.rejected
    assert result.rms_px < 0.45
    assert result.rms_px < published[1]  # saddle-fit corners fit better than the sample's


def test_intrinsics_match_published(result, published):
    """The issue's criterion: fx (and fy) within 0.5 % of OpenCV's published 535.9.

    Ours is 533.6 (-0.43 %): the published corners (cornerSubPix, 11 x 11 half-window)
    are biased on the far view left02; see docs/calibration.md for the tables."""
    K_pub = published[0]
    assert abs(result.K[0, 0] / K_pub[0, 0] - 1) < 0.005
    assert abs(result.K[1, 1] / K_pub[1, 1] - 1) < 0.005
    np.testing.assert_allclose(result.K[:2, 2], K_pub[:2, 2], atol=2.0)


def test_published_number_comes_from_the_11px_subpix_window(published):
    """Evidence for the difference: findChessboardCorners + cornerSubPix with OpenCV's
    sample's 11 x 11 half-window reproduces the published fx and RMS on these images."""
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
    image_points = []
    for path in sorted(DATA.glob("left*.jpg")):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(gray, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
        assert ok
        image_points.append(cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), (3, 30, 0.1)))
    rms, K, *_ = cv2.calibrateCamera([obj] * len(image_points), image_points, (640, 480), None, None,
                                     flags=cv2.CALIB_FIX_ASPECT_RATIO)
    assert abs(K[0, 0] / published[0][0, 0] - 1) < 0.001
    assert abs(rms - published[1]) < 0.03
