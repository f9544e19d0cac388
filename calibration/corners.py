"""Sub-pixel chessboard corners: a saddle-point fit to the smoothed image.

An X-junction of a chessboard is, locally, symmetric under a half turn about the corner
whatever the perspective, so the saddle point of a quadric fitted to the (Gaussian-
smoothed) image around it is an unbiased corner estimate. On synthetic boards with exact
truth (docs/calibration.md) this is 2-5x closer to the truth than findChessboardCornersSB
alone or cornerSubPix with any fixed window, and its window adapts to the local square
size, so it neither reaches into neighbouring corners on far boards nor wastes signal on
near ones.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

SMOOTH_SIGMA_PX = 1.0  # pre-smoothing of the image
WINDOW_FRACTION = 0.3  # fit window half-width as a fraction of the local square size
WINDOW_HALF_PX = (2, 8)  # bounds of the window half-width
ITERATIONS = 3  # re-centrings of the window on the estimate
MIN_CONTRAST_DN = 10.0  # a flatter window holds no corner to fit


def local_square_px(corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Per corner (N,): distance (px) to its nearest grid neighbour; corners (N, 2) row-major."""
    g = corners.reshape(rows, cols, 2)
    d = np.full((rows, cols), np.inf)
    dx = np.linalg.norm(np.diff(g, axis=1), axis=-1)
    dy = np.linalg.norm(np.diff(g, axis=0), axis=-1)
    d[:, :-1], d[:, 1:] = np.minimum(d[:, :-1], dx), np.minimum(d[:, 1:], dx)
    d[:-1], d[1:] = np.minimum(d[:-1], dy), np.minimum(d[1:], dy)
    return d.ravel()


@lru_cache(maxsize=None)
def _quadric_solver(half: int) -> tuple[np.ndarray, np.ndarray]:
    """(6, n) weighted least-squares solver of z = a x² + b xy + c y² + d x + e y + f on a
    (2 half + 1)² window, and the (n,) Gaussian weights it expects the samples scaled by."""
    y, x = (a.ravel().astype(float) for a in np.mgrid[-half:half + 1, -half:half + 1])
    weights = np.exp(-(x * x + y * y) / (2 * (half / 1.5) ** 2))
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1) * weights[:, None]
    return np.linalg.pinv(design), weights


def _saddle_offset(patch: np.ndarray, half: int) -> np.ndarray | None:
    """Saddle point (dx, dy) of the quadric fitted to ``patch`` relative to its centre, or
    None when the window is flat, the fit is not a saddle or the point lies outside the window."""
    if float(patch.max() - patch.min()) < MIN_CONTRAST_DN:
        return None
    solver, weights = _quadric_solver(half)
    a, b, c, d, e, _ = solver @ (patch.ravel() * weights)
    hessian = np.array([[2 * a, b], [b, 2 * c]])
    if np.linalg.det(hessian) >= 0:
        return None
    offset = np.linalg.solve(hessian, [-d, -e])
    return offset if np.abs(offset).max() <= half else None


def _refine_one(smooth: np.ndarray, point: np.ndarray, half: int) -> np.ndarray:
    h, w = smooth.shape
    p = point.copy()
    for _ in range(ITERATIONS):
        x0, y0 = int(round(p[0])), int(round(p[1]))
        if x0 - half < 0 or y0 - half < 0 or x0 + half >= w or y0 + half >= h:
            return point
        offset = _saddle_offset(smooth[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1], half)
        if offset is None:
            return point
        p = np.array([x0 + offset[0], y0 + offset[1]])
    return p if np.abs(p - point).max() <= half else point


def refine_saddle(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Refined corners (N, 2) px of a full (cols x rows, row-major) grid in a uint8 image.

    A corner whose fit fails (no saddle, window off the image, or a jump beyond the
    window) keeps its input position.
    """
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), SMOOTH_SIGMA_PX)
    corners = np.asarray(corners, float)
    halves = np.clip(np.floor(WINDOW_FRACTION * local_square_px(corners, cols, rows)), *WINDOW_HALF_PX)
    return np.array([_refine_one(smooth, p, int(r)) for p, r in zip(corners, halves)])
