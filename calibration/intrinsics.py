"""Intrinsics from board images: detection, calibrateCameraExtended, outlier rejection.

A view is an outlier when its RMS reprojection error exceeds
``max(OUTLIER_FACTOR * median, OUTLIER_FLOOR_PX)``; outliers are dropped one at a time
(worst first) and the camera recalibrated, so one bad view cannot hide another.
"""

from __future__ import annotations

import glob
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.boards import board_points, detect_board
from pipeline.errors import DataError
from pipeline.session import Board
from pipeline.progress import progress

log = logging.getLogger(__name__)

MIN_VIEWS = 5
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.5
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class View:
    """One board image: its file, corners (M, 2) px and corner indices (M,)."""

    path: Path
    image_points: np.ndarray
    indices: np.ndarray


@dataclass
class IntrinsicsResult:
    """calibrateCameraExtended on the accepted views."""

    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,)
    rms_px: float
    image_size: tuple[int, int]  # width, height
    views: list[View]  # accepted, in the order of per_view_px
    per_view_px: np.ndarray  # (V,)
    std: dict[str, float]  # 1-sigma of fx, fy, cx, cy, k1..k3
    cov: np.ndarray  # (9, 9) covariance of fx, fy, cx, cy, k1, k2, p1, p2, k3 (correlations kept)
    rejected: list[dict] = field(default_factory=list)  # {"image", "reason"}


def list_images(spec: Path) -> list[Path]:
    """Board images named by a folder or a glob pattern, sorted by name."""
    if spec.is_dir():
        files = [p for p in spec.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES]
    else:
        files = [Path(p) for p in glob.glob(str(spec))]
    return sorted(files)


def _read_and_detect(path: Path, board: Board) -> tuple[tuple[int, int] | None, View | None, str | None]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None, None, "unreadable image"
    size = (image.shape[1], image.shape[0])
    found = detect_board(image, board)
    if found is None:
        return size, None, "board not found"
    return size, View(path, found[0], found[1]), None


def detect_views(paths: list[Path], board: Board) -> tuple[list[View], list[dict], tuple[int, int]]:
    """Detect the board in every image (in parallel: cv2 releases the GIL).

    Returns the views found, the rejected images with reasons, and the common image
    size (width, height); an image of another size is rejected.
    """
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(progress(pool.map(lambda p: _read_and_detect(p, board), paths), desc="board images",
                                total=len(paths), unit="image"))
    sizes = [r[0] for r in results if r[0] is not None]
    size = max(set(sizes), key=sizes.count) if sizes else (0, 0)
    views, rejected = [], []
    for path, (img_size, view, reason) in zip(paths, results):
        if reason is None and img_size != size:
            reason = f"image size {img_size[0]}x{img_size[1]} differs from {size[0]}x{size[1]}"
        if reason is not None:
            log.warning("%s: rejected for intrinsics: %s", path, reason)
            rejected.append({"image": str(path), "reason": reason})
        else:
            views.append(view)
    return views, rejected, size


def _calibrate(views: list[View], board: Board, size: tuple[int, int]):
    obj = board_points(board).astype(np.float32)
    object_points = [obj[v.indices] for v in views]
    image_points = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, size, None, None)
    dist = dist.ravel()[:5]
    cov = intrinsics_covariance(object_points, image_points, K, dist, rvecs, tvecs)
    return rms, K, dist, std_in.ravel(), per_view.ravel(), cov


def intrinsics_covariance(object_points, image_points, K, dist, rvecs, tvecs) -> np.ndarray:
    """Full covariance (9, 9) of fx, fy, cx, cy, k1, k2, p1, p2, k3 from the calibration's normal equations.

    The Gauss-Newton information of the intrinsics with every view's pose eliminated (Schur
    complement), scaled by the residual variance as calibrateCameraExtended does; its diagonal
    is that function's std squared, and the off-diagonal keeps the correlations (fx-fy,
    cx-pose, k1-k2-k3) without which independent draws misproject by far more than the RMS.
    """
    info, sq, n_res = np.zeros((9, 9)), 0.0, 0
    for obj, img, rvec, tvec in zip(object_points, image_points, rvecs, tvecs):
        proj, J = cv2.projectPoints(obj, rvec, tvec, K, dist)
        Jp, Jk = J[:, :6], J[:, 6:15]
        B = Jk.T @ Jp
        info += Jk.T @ Jk - B @ np.linalg.solve(Jp.T @ Jp, B.T)
        sq += float(np.sum((proj - img) ** 2))
        n_res += J.shape[0]
    sigma2 = sq / max(n_res - 9 - 6 * len(rvecs), 1)
    return sigma2 * np.linalg.inv(info)


def _too_few_message(camera: str, spec: Path, n_images: int, n_usable: int, rejected: list[dict]) -> str:
    """The DataError text for fewer than MIN_VIEWS usable images: camera, folder, counts, reasons."""
    reasons: dict[str, int] = {}
    for r in rejected:
        key = "outlier" if r["reason"].startswith("outlier") else r["reason"].split(" differs")[0]
        reasons[key] = reasons.get(key, 0) + 1
    why = ", ".join(f"{k}: {n}" for k, n in reasons.items()) or "none rejected"
    return (f"camera '{camera}': only {n_usable} usable board images of {n_images} in {spec} "
            f"(need at least {MIN_VIEWS}; {why})")


def calibrate_intrinsics(spec: Path, board: Board, camera: str) -> IntrinsicsResult:
    """Calibrate one camera from the board images named by ``spec`` (folder or glob)."""
    paths = list_images(spec)
    if not paths:
        raise DataError(f"camera '{camera}': no board images at {spec}")
    views, rejected, size = detect_views(paths, board)
    while True:
        if len(views) < MIN_VIEWS:
            raise DataError(_too_few_message(camera, spec, len(paths), len(views), rejected))
        rms, K, dist, std_in, per_view, cov = _calibrate(views, board, size)
        worst = int(np.argmax(per_view))
        limit = max(OUTLIER_FACTOR * float(np.median(per_view)), OUTLIER_FLOOR_PX)
        if per_view[worst] <= limit or len(views) == MIN_VIEWS:
            break
        reason = f"outlier: reprojection {per_view[worst]:.2f} px > {limit:.2f} px"
        log.warning("%s: rejected for intrinsics: %s", views[worst].path, reason)
        rejected.append({"image": str(views[worst].path), "reason": reason})
        views.pop(worst)
    std = {name: float(s) for name, s in zip(_STD_NAMES, std_in)}
    return IntrinsicsResult(K=K, dist=np.asarray(dist, float), rms_px=float(rms), image_size=size,
                            views=views, per_view_px=per_view, std=std, cov=cov, rejected=rejected)
