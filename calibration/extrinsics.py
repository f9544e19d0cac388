"""World pose of a camera from one image of the board at a known world pose (solvePnP)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calibration.boards import detect_board, world_board_points
from pipeline.errors import DataError
from pipeline.session import Board, Camera

log = logging.getLogger(__name__)


@dataclass
class ExtrinsicsResult:
    rvec: np.ndarray  # (3,) world -> camera
    tvec: np.ndarray  # (3,) world -> camera (m)
    rms_px: float  # reprojection RMS of the world board's corners
    image_points: np.ndarray  # (M, 2) detected corners


def _board_pose_keys(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    for key in ("board_origin_m", "board_x_axis", "board_y_axis"):
        if getattr(camera, key) is None:
            raise DataError(f"camera '{camera.name}': key '{key}' is required with extrinsics_image")
    x, y = camera.board_x_axis, camera.board_y_axis
    nx, ny = np.linalg.norm(x), np.linalg.norm(y)
    if nx == 0 or ny == 0 or abs(np.dot(x, y)) > 1e-3 * nx * ny:
        raise DataError(f"camera '{camera.name}': board_x_axis and board_y_axis must be non-zero "
                        f"and perpendicular")
    return camera.board_origin_m, x, y


def solve_extrinsics(camera: Camera, board: Board, K: np.ndarray, dist: np.ndarray) -> ExtrinsicsResult:
    """Pose from ``camera.extrinsics_image``; DataError naming the image when it fails."""
    origin, x_axis, y_axis = _board_pose_keys(camera)
    path: Path = camera.extrinsics_image
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"camera '{camera.name}': {path}: extrinsics image missing or unreadable")
    found = detect_board(image, board)
    if found is None:
        raise DataError(f"camera '{camera.name}': {path}: board not found in the extrinsics image")
    uv, idx = found
    obj = world_board_points(board, origin, x_axis, y_axis)[idx]
    ok, rvec, tvec = cv2.solvePnP(obj, uv.reshape(-1, 1, 2), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise DataError(f"camera '{camera.name}': {path}: solvePnP failed")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv) ** 2, axis=1))))
    log.info("camera '%s': world pose from %s, %d corners, RMS %.3f px", camera.name, path.name, len(uv), rms)
    return ExtrinsicsResult(rvec=rvec.ravel(), tvec=tvec.ravel(), rms_px=rms, image_points=uv)
