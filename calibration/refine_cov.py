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
from dataclasses import dataclass

import numpy as np

from calibration.io import CameraCalibration
from calibration.refine_problem import Problem
from pipeline.reconstruct_std import BOARD_SHIFT_PX, board_corner_noise, intrinsics_cov

Residuals = Callable[[np.ndarray, Problem], np.ndarray]
PIXEL_STEP = 1e-4  # px: finite-difference step of a pixel shift (the residuals are smooth there)
INTRINSIC_STEPS = np.r_[np.full(4, 1e-3), np.full(5, 1e-6)]  # fx fy cx cy (px), k1 k2 p1 p2 k3
POSE_STEP = 1e-7  # rad or m, for d(rvec, tvec) / d(pose delta)
RIDGE = 1e-12  # of the normal matrix's mean diagonal (see _gain)


@dataclass
class ErrorSources:
    """What errs in the bundle's residuals at its solution, per unit of each error.

    white (rows,): each residual's white noise (in its own units); shifts: (dr (rows,), sigma) per
    constant pixel shift along u or v; intrinsics: per camera (dr (rows, 9), Sigma_k (9, 9)).
    """

    white: np.ndarray
    shifts: list[tuple[np.ndarray, float]]
    intrinsics: list[tuple[np.ndarray, np.ndarray]]


def error_sources(prob: Problem, x: np.ndarray, residuals: Residuals, tracker_bias_px: float) -> ErrorSources:
    """The sources of the module docstring, by finite differences of ``residuals`` (refine._residuals) at x."""
    r0 = residuals(x, prob)

    def change(changed: Problem, step: float) -> np.ndarray:
        return (residuals(x, changed) - r0) / step

    shifted = [(lambda a, h, rows=rows: _track_shifted(prob, rows, a, h), tracker_bias_px) for rows in _tracks(prob)]
    shifted += [(lambda a, h, c=c: _board_shifted(prob, c, a, h), BOARD_SHIFT_PX)
                for c, p in enumerate(prob.priors) if p.board_W is not None]
    shifts = [(change(shift(axis, PIXEL_STEP), PIXEL_STEP), sigma) for shift, sigma in shifted for axis in range(2)]
    intrinsics = [(np.column_stack([change(_with_intrinsic(prob, c, k, h), h) for k, h in enumerate(INTRINSIC_STEPS)]),
                   intrinsics_cov(cal)) for c, cal in enumerate(prob.base)]
    return ErrorSources(float(np.median(prob.sigma)) * _white_scale(prob, len(r0)), shifts, intrinsics)


@dataclass
class Linearised:
    """The bundle at its solution: J (rows, params) the whitened residuals' Jacobian (least_squares'
    ``jac``) and M = (J'J)^-1 J' (params, rows), its gain: a change dr of the residuals moves the
    solution by -M dr."""

    J: np.ndarray
    M: np.ndarray

    @classmethod
    def at(cls, jac) -> "Linearised":
        J = jac.toarray() if hasattr(jac, "toarray") else np.asarray(jac, float)
        return cls(J, _gain(J))


def refined_pose_covariances(prob: Problem, x: np.ndarray, lin: Linearised, sources: ErrorSources,
                             moved: Callable[[CameraCalibration, np.ndarray], CameraCalibration]) -> list[np.ndarray]:
    """Per camera c: (C, 6, 15) covariance of its pose (rvec, tvec in rad and m) with every camera d's
    15 parameters (rvec, tvec, fx fy cx cy, k1 k2 p1 p2 k3), d in the problem's order.

    x (6 C + G n_angles,): the solution; lin: the bundle linearised there; sources: :func:`error_sources`;
    moved: refine._moved.
    """
    M = lin.M
    cov = _propagated(M, sources)
    with_intrinsics = [-(M @ dr) @ Sk for dr, Sk in sources.intrinsics]  # Cov(x, k_d) (params, 9): dx = -M dr
    T = [_pose_jacobian(cal, x[6 * c: 6 * c + 6], moved) for c, cal in enumerate(prob.base)]
    pose = lambda c: slice(6 * c, 6 * c + 6)  # noqa: E731
    return [np.stack([np.hstack([T[c] @ cov[pose(c), pose(d)] @ T[d].T, T[c] @ with_intrinsics[d][pose(c)]])
                      for d in range(len(prob.base))]) for c in range(len(prob.base))]


def angle_variances(prob: Problem, x: np.ndarray, lin: Linearised, sources: ErrorSources, board_covs: list[np.ndarray],
                    moved: Callable[[CameraCalibration, np.ndarray], CameraCalibration]) -> tuple[float, float]:
    """The frames' mean angle variance (rad^2, per angle) with the refined poses, and with the board poses
    held, each error propagated through its own least squares.

    board_covs: per camera the board calibration's (15, 15) covariance (reconstruct_std.parameter_cov). Held,
    the board poses' errors (with the intrinsics' they absorbed) are a source of the angles' error; refined,
    the same intrinsics move the poses with the angles (:func:`refined_pose_covariances`).
    """
    J = lin.J
    refined = np.diag(_propagated(lin.M, sources))[prob.n_pose:]
    M_q = _gain(J[:, prob.n_pose:])  # the angles alone, the poses held
    held = ErrorSources(sources.white, sources.shifts, [])  # the intrinsics are in the board covariance
    board = np.diag(_propagated(M_q, held)).copy()
    for c, (cal, (dr_k, _)) in enumerate(zip(prob.base, sources.intrinsics)):
        T_inv = np.linalg.inv(_pose_jacobian(cal, x[6 * c: 6 * c + 6], moved))  # d delta / d(rvec, tvec)
        D = M_q @ np.hstack([J[:, 6 * c: 6 * c + 6] @ T_inv, dr_k])  # (angles, 15)
        board += np.einsum("ij,jk,ik->i", D, board_covs[c], D)
    return float(refined.mean()), float(board.mean())


def _gain(J: np.ndarray) -> np.ndarray:
    """M = (J'J)^-1 J' (params, rows). A vanishing ridge stands in for the pseudo-inverse (an angle no
    pixel of the used frames sees, a payload hidden there, gets no gain) at a twentieth of its time."""
    N = J.T @ J
    ridge = RIDGE * np.trace(N) / len(N)
    return np.linalg.solve(N + ridge * np.eye(len(N)), J.T)


def _propagated(M: np.ndarray, sources: ErrorSources) -> np.ndarray:
    """Cov (params, params) of the solution from every source, through the gain M (:func:`_gain`)."""
    cov = (M * sources.white**2) @ M.T
    for dr, sigma in sources.shifts:
        d = M @ dr
        cov += sigma**2 * np.outer(d, d)
    for dr, Sk in sources.intrinsics:
        D = M @ dr
        cov += D @ Sk @ D.T
    return cov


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
