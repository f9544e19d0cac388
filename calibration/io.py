"""The contract's calibration JSON, and the one projection function everyone uses.

``x_cam = R(rvec) x_W + tvec`` (OpenCV's convention); pixels follow OpenCV (origin at
the centre of the top-left pixel). Projection is OpenCV's own ``projectPoints`` so that
the synthetic rig and the pipeline cannot share a hand-written projection bug.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.io_utils import write_json_atomic


@dataclass
class CameraCalibration:
    """One camera: intrinsics K (3, 3), distortion (5,) k1 k2 p1 p2 k3, world pose."""

    camera: str
    image_size: tuple[int, int]  # width, height (px)
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,)
    rvec: np.ndarray  # (3,) world -> camera
    tvec: np.ndarray  # (3,) world -> camera (m)
    rms_px: float = float("nan")
    extra: dict = field(default_factory=dict)  # quality report, parameter std, ... (extension)

    @property
    def R(self) -> np.ndarray:
        """World-to-camera rotation (3, 3)."""
        return cv2.Rodrigues(np.asarray(self.rvec, dtype=float))[0]

    @property
    def centre_W(self) -> np.ndarray:
        """Camera centre in the world frame (3,)."""
        return -self.R.T @ np.asarray(self.tvec, dtype=float)

    def project(self, points_W) -> np.ndarray:
        """World points (N, 3) -> pixels (N, 2) through the full distorted model."""
        pts = np.asarray(points_W, dtype=float).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, np.asarray(self.rvec, float), np.asarray(self.tvec, float),
                                  np.asarray(self.K, float), np.asarray(self.dist, float))
        return uv.reshape(-1, 2)

    def to_camera(self, points_W) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3)."""
        return np.asarray(points_W, dtype=float).reshape(-1, 3) @ self.R.T + np.asarray(self.tvec, float)

    def to_json(self) -> dict:
        data = {
            "camera": self.camera,
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "K": np.asarray(self.K, float).tolist(),
            "dist": np.asarray(self.dist, float).ravel().tolist(),
            "rvec": np.asarray(self.rvec, float).ravel().tolist(),
            "tvec": np.asarray(self.tvec, float).ravel().tolist(),
            "rms_px": float(self.rms_px),
        }
        data.update(self.extra)
        return data


_REQUIRED = ("K", "dist", "rvec", "tvec")
SIZE_GUESSED = "image_size_guessed"  # in extra while a file without image_size has only the principal point's guess
# dist lengths cv2.projectPoints accepts: the contract's [k1, k2, p1, p2, k3] (4: k3 = 0), and, as an
# extension, the rational (k4-k6), thin-prism (s1-s4) and tilted (tau_x, tau_y) models, kept whole
DIST_LENGTHS = (4, 5, 8, 12, 14)


def calibration_from_json(data: dict, source: str = "calibration") -> CameraCalibration:
    """Validate a parsed calibration JSON; errors name ``source`` and the key."""
    for key in _REQUIRED:
        if key not in data:
            raise DataError(f"{source}: missing key '{key}'")
    try:
        K = np.asarray(data["K"], dtype=float).reshape(3, 3)
        d = np.asarray(data["dist"], dtype=float).ravel()
        if d.size not in DIST_LENGTHS:
            raise DataError(f"{source}: key 'dist' has {d.size} numbers; OpenCV's lens models take "
                            f"4, 5, 8, 12 or 14 ([k1, k2, p1, p2, k3, ...])")
        dist = np.zeros(max(5, d.size))
        dist[:d.size] = d
        if not dist[5:].any():
            dist = dist[:5]  # the contract's 5 numbers: the longer models' extra terms all zero
        rvec = np.asarray(data["rvec"], dtype=float).reshape(3)
        tvec = np.asarray(data["tvec"], dtype=float).reshape(3)
    except (ValueError, TypeError) as exc:
        raise DataError(f"{source}: K must be 3x3, dist 4-14 numbers, rvec/tvec 3 numbers ({exc})") from None
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        raise DataError(f"{source}: key 'K' needs positive finite focal lengths")
    for name, arr in (("dist", dist), ("rvec", rvec), ("tvec", tvec)):
        if not np.all(np.isfinite(arr)):
            raise DataError(f"{source}: key '{name}' has a non-finite value")
    size = data.get("image_size")
    extra = {k: v for k, v in data.items() if k not in (*_REQUIRED, "camera", "image_size", "rms_px")}
    if size is None:  # a stand-in until the frames say (pipeline.frames.calibration_for_frames)
        size = (int(round(2 * K[0, 2])) + 1, int(round(2 * K[1, 2])) + 1)
        extra[SIZE_GUESSED] = True
    rms = data.get("rms_px")
    return CameraCalibration(
        camera=str(data.get("camera", "")), image_size=(int(size[0]), int(size[1])), K=K, dist=dist,
        rvec=rvec, tvec=tvec, rms_px=float("nan") if rms is None else float(rms), extra=extra,
    )


def load_calibration(path: str | Path) -> CameraCalibration:
    """Read the contract's calibration JSON; a bad file is a one-line DataError naming it."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))  # -sig: tolerate a leading BOM
    except FileNotFoundError:
        raise DataError(f"{path}: calibration file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable calibration JSON ({exc})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: calibration JSON must be an object")
    return calibration_from_json(data, str(path))


def save_calibration(cal: CameraCalibration, path: str | Path) -> None:
    """Write the contract's calibration JSON atomically."""
    write_json_atomic(path, cal.to_json())
