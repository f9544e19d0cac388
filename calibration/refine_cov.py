"""The covariance of the poses the refinement solved for (calibration/refine.py).

Once the refine stage has moved a camera, the world board no longer fixes its pose alone:
the rig's markers over up to 200 frames do most of it, and the board image keeps only the
common rotation about A that no marker sees. The board pose's covariance then overstates
the pose's error many times (an outside check: std 0.06-0.12 deg against errors of
0.003-0.012 deg). Here the refined pose's covariance comes from the bundle itself, linearised
at its solution: with J the whitened residuals' Jacobian and M = (J'J)^-1 J' its gain, an error
dr in the residuals moves the parameters by dx = -M dr, and

  Cov(x) = M Cov_white M'  +  sum over constant shifts s of sigma_s^2 (M dr_s)(M dr_s)'
           +  sum over cameras d of (M dr_kd) Sigma_kd (M dr_kd)'

- white: the tracker's noise on the marker rows (as weighted); the board corners' own noise
  (board_corner_noise) on the prior rows, whose weight uses a floored sigma;
- constant shifts (dr_s per pixel along u and v): the tracker's sub-pixel bias of each
  (camera, marker) track (TRACKER_BIAS_PX, the same in every frame, so not averaged over the
  frames), and of each whole board image (BOARD_SHIFT_PX), as for a board pose;
- the intrinsics: a camera's K and distortion error moves every pose through the rig (dr_kd
  per unit of each of camera d's 9 intrinsics), with the intrinsics' covariance Sigma_kd.

The tracks' biases are most of it: a pose they move is a real error, and the angles the
refinement leaves with it are not cancelled by the same biased tracks in the reconstruction
(left out, the far-board sessions' std was 0.034 deg against 0.20 deg of theta1 error;
docs/calibration.md).

The pose part is turned from the solver's (rotation delta, centre shift) into (rvec, tvec).
Each camera keeps its pose's covariance with every camera's pose and intrinsics: the rig ties
the refined poses together (their common rotation about A is one error for all of them), so
they do not err independently as board poses do (reconstruct_std.joint_parameter_cov;
docs/calibration.md, "The refined pose's covariance").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from calibration.io import CameraCalibration
from calibration.refine_problem import Problem
from pipeline.reconstruct_std import BOARD_SHIFT_PX, board_corner_noise, intrinsics_cov

Residuals = Callable[[np.ndarray, Problem], np.ndarray]
PIXEL_STEP = 1e-4  # px: finite-difference step of a pixel shift (the residuals are smooth there)
INTRINSIC_STEPS = np.r_[np.full(4, 1e-3), np.full(5, 1e-6)]  # fx fy cx cy (px), k1 k2 p1 p2 k3
POSE_STEP = 1e-7  # rad or m, for d(rvec, tvec) / d(pose delta)


def refined_pose_covariances(prob: Problem, x: np.ndarray, jac, residuals: Residuals,
                             moved: Callable[[CameraCalibration, np.ndarray], CameraCalibration],
                             tracker_bias_px: float) -> list[np.ndarray]:
    """Per camera c: (C, 6, 15) covariance of its pose (rvec, tvec in rad and m) with every camera d's
    15 parameters (rvec, tvec, fx fy cx cy, k1 k2 p1 p2 k3), d in the problem's order.

    x (6 C + G n_angles,): the solution; jac (rows, params): the whitened residuals' Jacobian
    there (least_squares' ``jac``); residuals / moved: refine._residuals and refine._moved.
    """
    J = jac.toarray() if hasattr(jac, "toarray") else np.asarray(jac, float)
    M = np.linalg.pinv(J.T @ J) @ J.T  # (params, rows)
    r0 = residuals(x, prob)
    ref = float(np.median(prob.sigma))

    def gain(changed: Problem, step: float) -> np.ndarray:
        return -M @ ((residuals(x, changed) - r0) / step)  # dx per unit of the change (Gauss-Newton step)

    white = ref * _white_scale(prob, len(r0))
    cov = (M * white**2) @ M.T
    shifts = [(lambda a, h, rows=rows: _track_shifted(prob, rows, a, h), tracker_bias_px)
              for rows in _tracks(prob)]
    shifts += [(lambda a, h, c=c: _board_shifted(prob, c, a, h), BOARD_SHIFT_PX)
               for c, p in enumerate(prob.priors) if p.board_W is not None]
    for shifted, sigma in shifts:
        for axis in range(2):
            d = gain(shifted(axis, PIXEL_STEP), PIXEL_STEP)
            cov += sigma**2 * np.outer(d, d)
    with_intrinsics = []  # per camera d: Cov(x, k_d) (params, 9)
    for d, cal in enumerate(prob.base):
        Sk = intrinsics_cov(cal)
        D = np.column_stack([gain(_with_intrinsic(prob, d, k, h), h) for k, h in enumerate(INTRINSIC_STEPS)])
        cov += D @ Sk @ D.T
        with_intrinsics.append(D @ Sk)
    T = [_pose_jacobian(cal, x[6 * c: 6 * c + 6], moved) for c, cal in enumerate(prob.base)]
    pose = lambda c: slice(6 * c, 6 * c + 6)  # noqa: E731
    return [np.stack([np.hstack([T[c] @ cov[pose(c), pose(d)] @ T[d].T, T[c] @ with_intrinsics[d][pose(c)]])
                      for d in range(len(prob.base))]) for c in range(len(prob.base))]


def _tracks(prob: Problem) -> list[np.ndarray]:
    """(n,) bool rows of each (camera, marker) track's observations."""
    keys = sorted({(int(c), int(r)) for c, r in zip(prob.obs_cam, prob.obs_role)})
    return [(prob.obs_cam == c) & (prob.obs_role == r) for c, r in keys]


def _white_scale(prob: Problem, n_rows: int) -> np.ndarray:
    """(rows,) each residual's white noise in units of its weight's sigma: 1 on the marker rows; the
    board corners' own noise over the prior's floored sigma on a board prior's rows."""
    scale = np.ones(n_rows)
    start = 2 * len(prob.obs_cam)
    for cal, p in zip(prob.base, prob.priors):
        if p.board_W is not None:
            scale[start: start + p.size] = board_corner_noise(cal, len(p.board_W)) / p.sigma_px
        start += p.size
    return scale


def _track_shifted(prob: Problem, rows: np.ndarray, axis: int, step: float) -> Problem:
    """The problem with the observations ``rows`` (n,) bool (one camera's one marker) moved by step px."""
    uv = prob.obs_uv.copy()
    uv[rows, axis] += step
    return dataclasses.replace(prob, obs_uv=uv)


def _board_shifted(prob: Problem, c: int, axis: int, step: float) -> Problem:
    """The problem with camera c's whole board image moved by step px along axis (0: u, 1: v)."""
    uv = prob.priors[c].board_uv.copy()
    uv[:, axis] += step
    priors = list(prob.priors)
    priors[c] = dataclasses.replace(prob.priors[c], board_uv=uv)
    return dataclasses.replace(prob, priors=priors)


def _with_intrinsic(prob: Problem, c: int, k: int, step: float) -> Problem:
    """The problem with camera c's k-th intrinsic (fx fy cx cy k1 k2 p1 p2 k3) moved by step."""
    cal = prob.base[c]
    K, dist = np.array(cal.K, float), np.asarray(cal.dist, float).ravel().copy()
    if k < 4:
        K[[0, 1, 0, 1][k], [0, 1, 2, 2][k]] += step
    elif k - 4 < dist.size:
        dist[k - 4] += step
    base = list(prob.base)
    base[c] = dataclasses.replace(cal, K=K, dist=dist)
    return dataclasses.replace(prob, base=base)


def _pose_jacobian(cal: CameraCalibration, delta: np.ndarray, moved) -> np.ndarray:
    """d(rvec, tvec) / d(pose delta) (6, 6) at the solution's delta, by central differences."""
    def rt(d):
        m = moved(cal, d)
        return np.r_[np.asarray(m.rvec, float).ravel(), np.asarray(m.tvec, float).ravel()]
    steps = POSE_STEP * np.eye(6)
    return np.column_stack([(rt(delta + s) - rt(delta - s)) / (2 * POSE_STEP) for s in steps])
