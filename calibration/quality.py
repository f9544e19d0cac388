"""The per-camera quality report that goes into calibration/<cam>.json under "quality"."""

from __future__ import annotations

import logging

import numpy as np

from calibration.extrinsics import ExtrinsicsResult
from calibration.intrinsics import IntrinsicsResult

log = logging.getLogger(__name__)

RMS_WARN_PX = 1.0  # above this the corners or the lens model are suspect
COVERAGE_WARN = 0.5  # fraction of the image's grid cells that hold a corner
COVERAGE_GRID = (8, 6)  # cells across, down


def corner_coverage(points: np.ndarray, image_size: tuple[int, int]) -> float:
    """Fraction of an 8 x 6 grid of image cells holding at least one corner; points (N, 2) px."""
    w, h = image_size
    gx, gy = COVERAGE_GRID
    cx = np.clip((points[:, 0] / w * gx).astype(int), 0, gx - 1)
    cy = np.clip((points[:, 1] / h * gy).astype(int), 0, gy - 1)
    return len(set(zip(cx.tolist(), cy.tolist()))) / (gx * gy)


def quality_report(camera: str, intr: IntrinsicsResult, extr: ExtrinsicsResult | None) -> dict:
    """JSON-ready report: RMS, per-image errors, rejected images, parameter std and covariance, coverage, warnings."""
    points = np.concatenate([v.image_points for v in intr.views])
    coverage = corner_coverage(points, intr.image_size)
    warnings = []
    if intr.rms_px > RMS_WARN_PX:
        warnings.append(f"intrinsics RMS {intr.rms_px:.2f} px is above {RMS_WARN_PX} px")
    if coverage < COVERAGE_WARN:
        warnings.append(f"board corners cover only {coverage:.0%} of the image: distortion is poorly "
                        f"determined near the edges")
    if extr is not None and extr.rms_px > RMS_WARN_PX:
        warnings.append(f"world-board RMS {extr.rms_px:.2f} px is above {RMS_WARN_PX} px")
    for text in warnings:
        log.warning("camera '%s': %s", camera, text)
    return {
        "source": "board images",
        "rms_px": intr.rms_px,
        "per_image_px": {v.path.name: float(e) for v, e in zip(intr.views, intr.per_view_px)},
        "images_used": len(intr.views),
        "rejected": intr.rejected,
        "std": intr.std,
        "cov": intr.cov.tolist(),  # fx, fy, cx, cy, k1, k2, p1, p2, k3: the correlations the std leave out
        "coverage": coverage,
        "extrinsics_rms_px": None if extr is None else extr.rms_px,
        "warnings": warnings,
    }
