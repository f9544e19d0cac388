"""The calibration chessboard rendered per pixel through the distorted camera.

Board frame (the contract's [calibration.board]): corner (i, j) at (i s, j s, 0); the
checker spans squares a = -1..cols-1, b = -1..rows-1, square (a, b) black when a + b
is even, so the square diagonally outside corner (0, 0) (a = b = -1) is black and the
one outside the last corner is white (one count odd, one even). A white margin of one
square surrounds the checker. The printed face looks toward -z, z = x × y: a camera
sees it from the side opposite to board_x_axis × board_y_axis.
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.session import Board
from pipeline.synth.render import CameraView, Imaging, expose

BLACK_DN, WHITE_DN = 25.0, 215.0  # printed black and white under the lab light


def board_points(board: Board, margin_squares: float = 0.0) -> np.ndarray:
    """Inner corners (cols*rows, 3) in board coordinates, row-major (j, then i), as OpenCV
    orders object points; with ``margin_squares`` > 0 the 4 outline corners of the paper instead."""
    cols, rows = board.inner_corners
    s = board.square_m
    if margin_squares:
        lo, hx, hy = -(1 + margin_squares) * s, (cols + margin_squares) * s, (rows + margin_squares) * s
        return np.array([[lo, lo, 0], [hx, lo, 0], [hx, hy, 0], [lo, hy, 0]])
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * s, j.ravel() * s, np.zeros(i.size)], axis=1)


def _reflectance(bx: np.ndarray, by: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """Lit printed brightness (DN) and on-paper mask at board coordinates bx, by (...)."""
    cols, rows = board.inner_corners
    s = board.square_m
    a, b = np.floor(bx / s), np.floor(by / s)
    in_checker = (a >= -1) & (a <= cols - 1) & (b >= -1) & (b <= rows - 1)
    on_paper = (a >= -2) & (a <= cols) & (b >= -2) & (b <= rows)
    black = in_checker & ((a + b) % 2 == 0)
    shade = 1.0 - 0.15 * np.clip(by / (rows * s), 0, 1)  # the lab light falls off across the board
    return np.where(black, BLACK_DN, WHITE_DN) * shade, on_paper


def _board_coords(view: CameraView, R: np.ndarray, t: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Board-plane coordinates (bx, by) and ray-hits-front mask at pixel positions u, v (...)."""
    xy = view.rays.normalized(u, v)
    d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)  # need not be unit for a plane
    normal = R[:, 2]
    denom = d @ normal
    lam = (t @ normal) / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    local = (lam[..., None] * d - t) @ R  # camera -> board coordinates
    return local[..., 0], local[..., 1], lam > 0


def render_board(view: CameraView, board: Board, rvec: np.ndarray, tvec: np.ndarray, imaging: Imaging,
                 rng: np.random.Generator, supersample: int = 8) -> np.ndarray:
    """Image (H, W, 3) or (H, W) uint8 of the board at pose board -> camera (rvec, tvec).

    Exact area sampling where it matters: a pixel whose four corners fall in one square
    (or all off the paper) takes that square's value; only pixels that an edge crosses
    are supersampled n x n. The n x n grid quantises each edge's coverage, and over a
    board whose edges drift slowly across the pixel grid that error is a smooth (moire)
    field the corner detector follows: at n = 4 a far board 86 px wide (sweep 3's s8)
    had corners 0.09 px rms off with a 0.04 px gradient over the board, and its pose, noise
    free, came out 0.55 deg off; n = 8: 0.03 px, 0.23 deg; n = 16: 0.02 px, 0.22 deg.
    """
    w, h = view.calibration.image_size
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    t = np.asarray(tvec, float)
    cu, cv = np.meshgrid(np.arange(w + 1) - 0.5, np.arange(h + 1) - 0.5)
    bx, by, front = _board_coords(view, R, t, cu, cv)
    s = board.square_m
    cell = np.where(front, np.floor(bx / s) * 10007 + np.floor(by / s), np.nan)  # square id per pixel corner
    value, on = _reflectance(bx, by, board)
    on &= front
    cell = np.where(on, cell, -1.0)
    corners = np.stack([cell[:-1, :-1], cell[:-1, 1:], cell[1:, :-1], cell[1:, 1:]])
    mixed = np.any(corners != corners[0], axis=0)
    paper = np.where(on, value, 0.0)[:-1, :-1]
    frac = on[:-1, :-1].astype(float)
    vv, uu = np.nonzero(mixed)
    if vv.size:
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        ou, ov = (o.ravel() for o in np.meshgrid(offsets, offsets))
        sx, sy, sfront = _board_coords(view, R, t, uu[:, None] + ou, vv[:, None] + ov)
        sval, son = _reflectance(sx, sy, board)
        son &= sfront
        frac[vv, uu] = son.mean(-1)
        paper[vv, uu] = np.where(son, sval, 0.0).sum(-1) / np.maximum(son.sum(-1), 1)
    img = view.background * (1 - frac[..., None]) + (frac * paper)[..., None]
    return expose(img.astype(np.float32), view, imaging, rng)


def world_board_pose(view: CameraView, origin_m, x_axis, y_axis) -> tuple[np.ndarray, np.ndarray]:
    """Board -> camera (rvec (3,), tvec (3,)) of a board whose corner (0, 0) is at the world
    point ``origin_m`` with corner columns along ``x_axis`` and rows along ``y_axis`` (unit (3,))."""
    cal = view.calibration
    R_wb = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1)
    R = cal.R @ R_wb
    t = cal.R @ np.asarray(origin_m, float) + np.asarray(cal.tvec, float)
    return cv2.Rodrigues(R)[0].ravel(), t


def board_visible(view: CameraView, board: Board, rvec, tvec, border_px: float = 4.0) -> bool:
    """True when the whole printed board (with its margin) lies inside the image, facing the camera."""
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    outline = board_points(board, margin_squares=1.0)
    cam = outline @ R.T + tvec
    if np.any(cam[:, 2] <= 0.05) or R[:, 2] @ np.mean(cam, 0) <= 0:
        return False
    uv, _ = cv2.projectPoints(outline, np.asarray(rvec, float), np.asarray(tvec, float),
                              view.calibration.K, view.calibration.dist)
    uv = uv.reshape(-1, 2)
    w, h = view.calibration.image_size
    return bool(np.all(uv >= border_px) and np.all(uv[:, 0] <= w - 1 - border_px)
                and np.all(uv[:, 1] <= h - 1 - border_px))


def calibration_poses(view: CameraView, board: Board, n: int, rng: np.random.Generator):
    """n varied board -> camera poses (rvec, tvec) with the whole board in view: tilts up to
    ±40° about both board axes, ±25° about the normal, sizes 35-65 % of the image width,
    placed all over the image so the distortion is seen."""
    cal = view.calibration
    w, h = cal.image_size
    cols, rows = board.inner_corners
    extent = (cols + 3) * board.square_m  # printed width incl. margins
    centre_b = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * board.square_m
    poses = []
    for _ in range(200 * n):
        if len(poses) == n:
            break
        tilt = np.radians(rng.uniform([-40, -40, -25], [40, 40, 25]))
        R = cv2.Rodrigues(np.array([tilt[0], 0, 0]))[0] @ cv2.Rodrigues(np.array([0, tilt[1], 0]))[0] \
            @ cv2.Rodrigues(np.array([0, 0, tilt[2]]))[0]
        depth = cal.K[0, 0] * extent / (rng.uniform(0.35, 0.65) * w)
        target = rng.uniform([0.2 * w, 0.2 * h], [0.8 * w, 0.8 * h])
        ray = view.rays.directions(np.array([target[0]]), np.array([target[1]]))[0]
        t = ray / ray[2] * depth - R @ centre_b
        rvec = cv2.Rodrigues(R)[0].ravel()
        if board_visible(view, board, rvec, t):
            poses.append((rvec, t))
    if len(poses) < n:
        raise ValueError(f"camera {cal.camera}: could place only {len(poses)} of {n} board poses in view")
    return poses
