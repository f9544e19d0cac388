"""Camera calibration: board detection, intrinsics, world extrinsics, the contract's JSON.

``calibrate_camera(session, camera)`` is the stage entry point; see docs/calibration.md.
"""

from __future__ import annotations

import logging

import cv2

from calibration.extrinsics import solve_extrinsics
from calibration.intrinsics import calibrate_intrinsics
from calibration.io import CameraCalibration, load_calibration, save_calibration
from calibration.quality import quality_report
from pipeline.errors import DataError
from pipeline.session import Camera, Session

log = logging.getLogger(__name__)

__all__ = ["CameraCalibration", "calibrate_camera", "load_calibration", "save_calibration"]


def _check_board(session: Session) -> None:
    board = session.board
    if board.type == "charuco" and not hasattr(cv2.aruco, board.dictionary):
        raise DataError(f"{session.toml_path}: key 'calibration.board.dictionary': unknown ArUco "
                        f"dictionary '{board.dictionary}'")


def calibrate_camera(session: Session, camera: Camera) -> CameraCalibration:
    """The calibration of one camera: its JSON if given (it wins), else from board images.

    Raises DataError naming the camera and file when no usable calibration results.
    """
    if camera.calibration is not None:
        if camera.calibration.exists() or camera.intrinsics_images is None:
            cal = load_calibration(camera.calibration)
            cal.camera = camera.name
            cal.extra.setdefault("quality", {"source": str(camera.calibration)})
            return cal
        log.warning("camera '%s': %s not found; calibrating from board images", camera.name,
                    camera.calibration)
    _check_board(session)
    intr = calibrate_intrinsics(camera.intrinsics_images, session.board, camera.name)
    extr = None
    if camera.extrinsics_image is not None:
        extr = solve_extrinsics(camera, session.board, intr.K, intr.dist)
    else:
        log.warning("camera '%s': no extrinsics_image: the world frame is the camera frame", camera.name)
    rvec = extr.rvec if extr is not None else [0.0, 0.0, 0.0]
    tvec = extr.tvec if extr is not None else [0.0, 0.0, 0.0]
    log.info("camera '%s': fx %.2f fy %.2f cx %.2f cy %.2f, RMS %.3f px from %d images", camera.name,
             intr.K[0, 0], intr.K[1, 1], intr.K[0, 2], intr.K[1, 2], intr.rms_px, len(intr.views))
    return CameraCalibration(camera=camera.name, image_size=intr.image_size, K=intr.K, dist=intr.dist,
                             rvec=rvec, tvec=tvec, rms_px=intr.rms_px,
                             extra={"quality": quality_report(camera.name, intr, extr)})
