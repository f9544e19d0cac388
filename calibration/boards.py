"""Calibration boards: object points and corner detection in the contract's ordering.

Corner (i, j) is column i, row j of the inner corners; flat index ``j * cols + i``
(OpenCV's row-major order). Corner (0, 0) is the inner corner whose diagonal outside
square is black, and the board is seen from the side opposite to x × y, so in the
image the turn from the column direction to the row direction has the same sense as
the turn from u (right) to v (down). OpenCV's detectors may return the grid starting
at any corner; :func:`canonical_order` reorders it.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from calibration.corners import refine_saddle
from pipeline.log_once import warn_once
from pipeline.session import Board

log = logging.getLogger(__name__)

# Normal flags first (fast); the exhaustive search only for images where that fails.
_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
_SB_FLAGS_HARD = _SB_FLAGS | cv2.CALIB_CB_EXHAUSTIVE


def board_points(board: Board) -> np.ndarray:
    """Board-frame corner positions (N, 3), metres, z = 0, index ``j * cols + i``."""
    cols, rows = board.inner_corners
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel(), j.ravel(), np.zeros(cols * rows)], -1).astype(float) * board.square_m


def world_board_points(board: Board, origin, x_axis, y_axis) -> np.ndarray:
    """World positions (N, 3) of the corners: origin + i*square*x_axis + j*square*y_axis."""
    x = np.asarray(x_axis, float) / np.linalg.norm(x_axis)
    y = np.asarray(y_axis, float) / np.linalg.norm(y_axis)
    p = board_points(board)
    return np.asarray(origin, float) + p[:, :1] * x + p[:, 1:2] * y


def to_gray8(image: np.ndarray) -> np.ndarray:
    """Any frame (H, W) or (H, W, 3), 8- or 16-bit -> (H, W) uint8 for the detectors."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    return image


def _grid_variants(corners: np.ndarray, cols: int, rows: int):
    """The four reorderings of a (rows, cols, 2) grid that keep its shape."""
    g = corners.reshape(rows, cols, 2)
    yield g
    yield g[::-1, ::-1]
    yield g[::-1, :]
    yield g[:, ::-1]


def _is_black_corner(gray: np.ndarray, g: np.ndarray) -> bool:
    """True when the square diagonally outside corner (0, 0) is darker than its neighbour.

    The neighbour is the square across the first row (between columns 0 and 1, outside
    row 0), which has the other colour; g is the (rows, cols, 2) corner grid.
    """
    c00, c10, c01, c11 = g[0, 0], g[0, 1], g[1, 0], g[1, 1]
    h, w = gray.shape

    def sample(p):
        x, y = np.clip(np.round(p).astype(int), [0, 0], [w - 1, h - 1])
        return int(gray[y, x])

    return sample(c00 - 0.5 * (c11 - c00)) < sample(c00 + 0.5 * (c10 - c01))


def _turn_sign(g: np.ndarray) -> float:
    """Sign of (column direction) × (row direction) in image coordinates, >0 like u × v."""
    di = g[0, -1] - g[0, 0]
    dj = g[-1, 0] - g[0, 0]
    return float(di[0] * dj[1] - di[1] * dj[0])


def canonical_order(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Reorder detected corners (N, 2) to the contract's (0, 0)-is-black ordering."""
    cols, rows = board.inner_corners
    for g in _grid_variants(np.asarray(corners, float), cols, rows):
        if _turn_sign(g) > 0 and _is_black_corner(gray, g):
            return g.reshape(-1, 2).copy()
    # Only an unreadable (saturated/blurred) outside square gets here; keep the handedness.
    log.warning("board corner (0, 0) colour is ambiguous; ordering by handedness only")
    g = next(g for g in _grid_variants(np.asarray(corners, float), cols, rows) if _turn_sign(g) > 0)
    return g.reshape(-1, 2).copy()


def detect_chessboard(gray: np.ndarray, board: Board) -> np.ndarray | None:
    """Inner corners (N, 2) px of a chessboard in a (H, W) uint8 image, or None.

    findChessboardCornersSB finds and orders the grid; a saddle-point fit
    (:func:`calibration.corners.refine_saddle`) then places each corner.
    """
    found, corners = cv2.findChessboardCornersSB(gray, board.inner_corners, flags=_SB_FLAGS)
    if not found:
        found, corners = cv2.findChessboardCornersSB(gray, board.inner_corners, flags=_SB_FLAGS_HARD)
    if not found:
        return None
    ordered = canonical_order(gray, corners.reshape(-1, 2), board)
    return refine_saddle(gray, ordered, *board.inner_corners)


def charuco_board(board: Board, legacy: bool = False) -> cv2.aruco.CharucoBoard:
    """OpenCV's ChArUco board with (cols + 1) x (rows + 1) squares; ``legacy``: the layout of OpenCV < 4.6."""
    cols, rows = board.inner_corners
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    out = cv2.aruco.CharucoBoard((cols + 1, rows + 1), board.square_m, board.marker_m, dictionary)
    out.setLegacyPattern(legacy)
    return out


def detect_charuco(gray: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """ChArUco corners (M, 2) px and their flat indices (M,), or None when fewer than 6.

    The flat index is OpenCV's ChArUco corner id (row-major over the inner corners), so the
    ordering is the board's own; a partly hidden board still gives usable corners. Boards
    printed with OpenCV < 4.6 have another layout when the square rows are even (the first
    square white, not black): their markers sit on other squares, so the current layout
    finds none. That layout is tried next, with the same corner ids and positions.
    """
    for legacy in (False, True):
        ch_corners, ch_ids, _, _ = cv2.aruco.CharucoDetector(charuco_board(board, legacy)).detectBoard(gray)
        if ch_ids is not None and len(ch_ids) >= 6:
            if legacy:
                warn_once(log, ("charuco-legacy", board), "ChArUco board found in OpenCV's legacy layout "
                          "(boards printed with OpenCV < 4.6); corner ids are the same", level=logging.INFO)
            return ch_corners.reshape(-1, 2).astype(float), ch_ids.ravel().astype(int)
    return None


def detect_board(image: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """Board corners in any frame: (image points (M, 2) px, flat corner indices (M,)) or None.

    Index k is corner (k % cols, k // cols); look the object points up in
    :func:`board_points` or :func:`world_board_points`.
    """
    gray = to_gray8(image)
    if board.type == "charuco":
        return detect_charuco(gray, board)
    corners = detect_chessboard(gray, board)
    return None if corners is None else (corners, np.arange(len(corners)))
