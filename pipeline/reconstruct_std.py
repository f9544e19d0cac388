"""The calibration's share of the angles' std: systematic pixel errors propagated per frame.

The filter's std covers the tracker's white pixel noise only. A calibration error shifts
all of a camera's pixels the same way in every frame, which no filtering averages away.
Per grid frame, with H (m, a) = dz/dq the pixels' sensitivity to the a angles (all cameras,
hook and payload) and W = R^-1 the filter's pixel weights, the least-squares gain
G = (H' W H + L)^-1 H' W (a, m) maps a systematic pixel shift dz to an angle error dq = G dz,
so Cov_calib(q) = sum over cameras c of G_c C_c G_c', where C_c = J_c Sigma_c J_c' is the
pixel covariance of camera c's markers from its calibration parameters' covariance Sigma_c
(J_c (m_c, 15) from cv2.projectPoints: rvec, tvec, fx fy, cx cy, k1 k2 p1 p2 k3).

Sigma_c: the intrinsics' full covariance from the calibration's quality report
(``extra["quality"]["cov"]``, the k1-k2-k3 and fx-fy correlations kept; an older report's
focal and centre std alone; defaults 0.1 % focal, 0.5 px centre, distortion 0); the pose from the world-board image
when the session describes it: solvePnP's covariance sigma^2 (J_b' J_b)^-1 of the board's
corner pixels (sigma: the report's extrinsics RMS) plus a shift of the whole board image (BOARD_SHIFT_PX),
and the pose's correlation with the intrinsics (the pose absorbs an intrinsics error so that
the board stays reprojected, which pins the pixels near it). Without a board: 0.1 deg and
5 mm per axis on rvec and tvec, independent.
"""

from __future__ import annotations

import dataclasses
import logging

import cv2
import numpy as np

from calibration.boards import world_board_points
from calibration.io import CameraCalibration
from pipeline.session import Session
from pipeline.ukf_model import MarkerProjector, sphere_image_centre

log = logging.getLogger(__name__)

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")  # jacobian columns 6..14
# The world board's corner error: the PnP residuals' white noise (from the report's extrinsics RMS) and
# a shift of the whole board image that the pose absorbs, so the residuals cannot show it (the corner
# detector's own bias). On 12 clean-rendered world boards with their true intrinsics the poses' errors
# beyond the white noise lay all in the two best-determined directions of the pose (z^2 6.1 and 2.65;
# 0.5-0.7 in the four others, which carry 99 % of what the rig's image feels): a shift of 0.005 px per
# axis gives mean Mahalanobis^2 / 6 0.82 (white alone 1.87). The former 0.02 px of white corner noise
# in quadrature spread it over every direction: the rig's pixels then got 1.7x their error's variance
# (docs/reconstruction.md, "The world board's corner error").
BOARD_SHIFT_PX = 0.005
BOARD_SIGMA_UNSTATED_PX = 0.05  # a calibration file whose quality report states no extrinsics RMS
ANGLE_PRIOR_RAD = 0.5  # weak prior in the gain: an unobservable angle gets a large, finite std
PIVOT_PRIOR_M = 0.3  # and the pivot offset (the filter's prior std of dA)
FD_STEP_RAD = 1e-6
FD_STEP_M = 1e-6  # finite-difference step of A along its velocity


def _projection_jacobian(cal: CameraCalibration, points_W: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> d pixels / d calibration parameters (2N, 15).

    OpenCV's columns follow the dist vector: for a longer lens model (rational, thin prism,
    tilted: 8-14 numbers) the first 15 are still rvec, tvec, fx fy, cx cy, k1 k2 p1 p2 k3; the
    extra terms' uncertainty is not part of the contract's covariance, so their columns go.
    """
    _, J = cv2.projectPoints(points_W.reshape(-1, 1, 3), np.asarray(cal.rvec, float), np.asarray(cal.tvec, float),
                             np.asarray(cal.K, float), np.asarray(cal.dist, float))
    return J[:, :15]


def intrinsics_cov(cal: CameraCalibration) -> np.ndarray:
    """Covariance (9, 9) of fx fy cx cy k1 k2 p1 p2 k3 as the file states it: the quality report's
    full covariance, else its std (focal and centre; the distortion then taken as known), else 0.

    Only the full matrix describes the distortion: k1, k2, k3 are correlated at about -0.95,
    so their marginal std drawn independently would misproject by many times the calibration's
    RMS.
    """
    quality = cal.extra.get("quality") or {}
    cov = quality.get("cov")
    if cov is not None and np.shape(cov) == (9, 9) and np.all(np.isfinite(cov)):
        return np.asarray(cov, float)
    std = quality.get("std") or {}
    s = [float(std[k]) if std.get(k) is not None and np.isfinite(std[k]) else 0.0 for k in INTRINSIC_NAMES[:4]]
    return np.diag(np.r_[np.square(s), np.zeros(5)])


def _stated_pose_cov(cal: CameraCalibration) -> np.ndarray:
    """Covariance (6, 6) of (rvec, tvec) a calibration file states (extension: quality.pose_cov (6, 6)
    or quality.pose_std (6,), rad and m), else 0."""
    quality = cal.extra.get("quality") or {}
    cov, std = quality.get("pose_cov"), quality.get("pose_std")
    if cov is not None and np.shape(cov) == (6, 6) and np.all(np.isfinite(cov)):
        return np.asarray(cov, float)
    if std is not None and np.shape(std) == (6,) and np.all(np.isfinite(std)):
        return np.diag(np.square(np.asarray(std, float)))
    return np.zeros((6, 6))


def _refined_pose_cov(cal: CameraCalibration) -> tuple[np.ndarray, np.ndarray] | None:
    """(pose (6, 6), pose-intrinsics (6, 9)) covariance of a pose the refine stage moved, else None."""
    refined = cal.extra.get("refinement") or {}
    cov, cross = refined.get("pose_cov"), refined.get("pose_intrinsics_cov")
    if not refined.get("applied") or np.shape(cov) != (6, 6) or np.shape(cross) != (6, 9):
        return None
    return np.asarray(cov, float), np.asarray(cross, float)


def stated_exact(cal: CameraCalibration) -> bool:
    """A calibration stating rms_px = 0 and no parameter std or covariance: exact (synthetic). The refine
    stage holds such a pose (calibration/refine_problem.py), so it stays exact."""
    quality = cal.extra.get("quality") or {}
    return cal.rms_px == 0 and not quality.get("std") and quality.get("cov") is None


def unstated_uncertainty(cal: CameraCalibration, board_W: np.ndarray | None) -> list[str]:
    """What of the calibration's uncertainty is unknown, so left out of the std: [], or names."""
    if stated_exact(cal):
        return []
    missing = [] if intrinsics_cov(cal).any() else ["intrinsics (quality.cov or quality.std)"]
    if board_W is None and not _stated_pose_cov(cal).any() and _refined_pose_cov(cal) is None:
        missing.append("world pose (quality.pose_cov or quality.pose_std)")
    return missing


def parameter_cov(cal: CameraCalibration, board_W: np.ndarray | None) -> np.ndarray:
    """Covariance (15, 15) of (rvec, tvec, fx, fy, cx, cy, k1, k2, p1, p2, k3).

    board_W (B, 3): world corners of the board image that fixed the pose, or None.
    With a board: d pose = -M (J_bk d k + e + 1 s), M = (J_bp' J_bp)^-1 J_bp', e ~ N(0, sigma^2 I) the
    corners' white noise, s ~ N(0, BOARD_SHIFT_PX^2 I_2) a shift of the whole board image.
    Without: the pose covariance the file states, else 0. A pose the refine stage moved: the
    refinement's own covariance (calibration/refine_cov.py), whatever fixed it before. Nothing is assumed that the
    calibration does not state (:func:`unstated_uncertainty` names what is left out).
    A calibration stating rms_px = 0 and no parameter std is exact (synthetic): zero.
    The one calibration covariance of the pipeline: the per-frame std here and the error
    budget's Monte Carlo (perturbed_calibrations) both use it, through :func:`joint_parameter_cov`.
    """
    if stated_exact(cal):
        return np.zeros((15, 15))
    Sk = intrinsics_cov(cal)
    S = np.zeros((15, 15))
    S[6:, 6:] = Sk
    refined = _refined_pose_cov(cal)
    if refined is not None:
        S[:6, :6], S[:6, 6:] = refined
        S[6:, :6] = S[:6, 6:].T
        return S
    if board_W is None:
        S[:6, :6] = _stated_pose_cov(cal)
        return S
    J = _projection_jacobian(cal, board_W)
    Jp, Jk = J[:, :6], J[:, 6:15]
    info_inv = np.linalg.inv(Jp.T @ Jp)
    M = info_inv @ Jp.T  # (6, 2B)
    noise = board_corner_noise(cal, len(board_W))
    shifted = M @ np.tile(np.eye(2), (J.shape[0] // 2, 1))  # d pose / d (the whole board image moved) (6, 2)
    T = -M @ Jk  # d pose / d k through the board fit (6, 9)
    S[:6, :6] = T @ Sk @ T.T + noise**2 * info_inv + BOARD_SHIFT_PX**2 * shifted @ shifted.T
    S[:6, 6:] = T @ Sk
    S[6:, :6] = S[:6, 6:].T
    return S


def board_corner_noise(cal: CameraCalibration, n_corners: int) -> float:
    """Per-axis white noise (px) of the world board's corner pixels: the quality report's extrinsics
    RMS (a 2-D distance over the corners) with the pose's 6 fitted degrees of freedom given back."""
    rms = (cal.extra.get("quality") or {}).get("extrinsics_rms_px")
    if rms is None:
        return BOARD_SIGMA_UNSTATED_PX
    return float(rms) * np.sqrt(n_corners / max(2 * n_corners - 6, 1))


def joint_parameter_cov(calibrations: dict[str, CameraCalibration], boards: dict[str, np.ndarray | None]) -> np.ndarray:
    """Covariance (15 C, 15 C) of the C cameras' parameters (in the dict's order), each camera's 15 as in
    :func:`parameter_cov`; boards: each camera's world-board corners (:func:`board_corners`) or None.

    Cameras calibrated apart err independently (block diagonal). Poses the refine stage moved do not: the
    same rig's markers fixed them all, and their common rotation about A (which no marker sees) is one
    error shared by every camera, so the refinement states each pose's covariance with the other cameras'
    poses and intrinsics (``refinement.cross_cov``, calibration/refine_cov.py).
    """
    n = len(calibrations)
    S = np.zeros((15 * n, 15 * n))
    index = {name: i for i, name in enumerate(calibrations)}
    for i, (name, cal) in enumerate(calibrations.items()):
        S[15 * i: 15 * i + 15, 15 * i: 15 * i + 15] = parameter_cov(cal, boards[name])
    exact = [stated_exact(cal) for cal in calibrations.values()]
    for i, cal in enumerate(calibrations.values()):
        if _refined_pose_cov(cal) is None or exact[i]:
            continue
        for other, block in (cal.extra["refinement"].get("cross_cov") or {}).items():
            j = index.get(other)
            # with an exact camera (zero block) a covariance would not be one: its angles' variance came out
            # negative, the std NaN (an outside check: a board camera refined beside an exact JSON one)
            if j is not None and j != i and not exact[j] and np.shape(block) == (6, 15):
                S[15 * i: 15 * i + 6, 15 * j: 15 * j + 15] = block
                S[15 * j: 15 * j + 15, 15 * i: 15 * i + 6] = np.transpose(block)
    return S


def perturbed_calibrations(calibrations: dict[str, CameraCalibration], rng: np.random.Generator,
                           boards: dict[str, np.ndarray | None]) -> dict[str, CameraCalibration]:
    """One draw of every camera's calibration from N(cal, joint_parameter_cov): poses, K and distortion together."""
    draw = rng.multivariate_normal(np.zeros(15 * len(calibrations)), joint_parameter_cov(calibrations, boards),
                                   method="eigh").reshape(-1, 15)
    return {name: _shifted(cal, d) for (name, cal), d in zip(calibrations.items(), draw)}


def _shifted(cal: CameraCalibration, d: np.ndarray) -> CameraCalibration:
    """cal with its 15 parameters (rvec, tvec, fx fy cx cy, k1 k2 p1 p2 k3) moved by d (15,)."""
    K = np.array(cal.K, float)
    K[[0, 1, 0, 1], [0, 1, 2, 2]] += d[6:10]
    dist = np.asarray(cal.dist, float).ravel()
    dist = np.r_[dist, np.zeros(max(0, 5 - dist.size))]
    dist[:5] += d[10:15]
    return dataclasses.replace(cal, rvec=np.asarray(cal.rvec, float).ravel() + d[:3],
                               tvec=np.asarray(cal.tvec, float).ravel() + d[3:6], K=K, dist=dist)


def board_corners(session: Session, camera: str) -> np.ndarray | None:
    """World corners (B, 3) of the camera's world-board image when session.toml describes it, else None."""
    cam = next((c for c in session.cameras if c.name == camera), None)
    if cam is None or cam.calibration is not None or cam.extrinsics_image is None or cam.board_origin_m is None:
        return None
    return world_board_points(session.board, cam.board_origin_m, cam.board_x_axis, cam.board_y_axis)


def camera_gains(h: MarkerProjector, x: np.ndarray, A: np.ndarray, cam_roles: list[np.ndarray],
                 sigma_px: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Per camera c with roles: (c, G_c (N, p, m_c), H_c (N, m_c, p)): the least-squares gain of its
    pixels on the position coordinates and their sensitivity to them; p = the angles (first
    n_angles rows), then the pivot offset dA (3) where the layout has one, so that a pixel shift
    the pivot's own pixels explain moves dA, not the angles (sweep 6: a calibration share that
    left dA out was 4-25x the error).

    G_c = (H' W H + L)^-1 H_c' W_c over all cameras' H (see the module docstring): a systematic
    pixel shift dz_c of camera c moves the coordinates by G_c dz_c.
    """
    lay = h.layout
    N, p = len(x), lay.n_pos
    # sigma-point-style batch: the state and a perturbation of each coordinate, per frame: (N, 1 + p, n)
    X = np.repeat(x[:, None, :], 1 + p, axis=1)
    X[:, 1:, lay.block(0)] += FD_STEP_RAD * np.eye(p)  # rad for the angles, m for dA (same 1e-6 step)
    A_rep = np.repeat(A, 1 + p, axis=0)
    prior = np.r_[np.full(lay.n_angles, ANGLE_PRIOR_RAD), np.full(p - lay.n_angles, PIVOT_PRIOR_M)]
    info = np.tile(np.diag(prior**-2.0), (N, 1, 1))  # H' W H + L, (N, p, p)
    weighted = []
    for c, roles in enumerate(cam_roles):
        if len(roles) == 0:
            continue
        Z = h(X.reshape(-1, lay.n), A_rep, c, roles).reshape(N, 1 + p, -1)
        H = np.swapaxes(Z[:, 1:] - Z[:, :1], 1, 2) / FD_STEP_RAD  # (N, m_c, a)
        info += np.einsum("nma,nmb->nab", H, H) / sigma_px[c] ** 2
        weighted.append((c, H))
    info_inv = np.linalg.inv(info)
    return [(c, np.einsum("nab,nmb->nam", info_inv, H) / sigma_px[c] ** 2, H) for c, H in weighted]


def pixel_covariances(h: MarkerProjector, x: np.ndarray, A: np.ndarray, cam_roles: list[np.ndarray],
                      joint_cov: np.ndarray) -> np.ndarray:
    """C (N, m, m) px^2: the markers' pixel covariance from the calibrations' joint covariance
    joint_cov (15 C, 15 C) (:func:`joint_parameter_cov`), at the states x (N, n); the cameras with
    roles stacked in order, as :func:`camera_gains` stacks them (m their pixel count)."""
    N, blocks = len(x), []
    for c, roles in enumerate(cam_roles):
        if len(roles) == 0:
            continue
        R, t = h.poses[c]
        P = h.points(x, A)[:, roles, :].reshape(-1, 3)
        if h.sphere_correction:
            P = sphere_image_centre(R, t, P, np.tile(h.radii[roles], N))
        blocks.append((c, _projection_jacobian(h.cals[c], P).reshape(N, 2 * len(roles), 15)))
    return np.concatenate([np.concatenate([np.einsum("nmp,pq,nlq->nml", Jc, joint_cov[15 * c: 15 * c + 15,
                                                                                     15 * d: 15 * d + 15], Jd)
                                           for d, Jd in blocks], axis=2) for c, Jc in blocks], axis=1)


def calibration_std(G: np.ndarray, C: np.ndarray, n_angles: int) -> np.ndarray:
    """Per-frame std (N, a) rad of the angles from the cameras' calibration errors: Cov(q) = G C G',
    G (N, p, m) the stacked gains (:func:`camera_gains`), C (N, m, m) :func:`pixel_covariances`."""
    var = np.einsum("nam,nml,nal->na", G, C, G)[:, :n_angles]
    # C is positive semi-definite (joint_parameter_cov), so below zero is rounding; more is said, not left a NaN
    if np.any(var < -1e-9 * max(float(np.abs(var).max()), 1e-30)):
        log.warning("reconstruct: the calibrations' joint covariance is not positive semi-definite (angle variances "
                    "down to %.3g rad^2): their quality / refinement keys disagree; the calibration std is clipped "
                    "at 0 there", float(var.min()))
    return np.sqrt(np.maximum(var, 0.0))


def angles_per_shift(h: MarkerProjector, x: np.ndarray, A: np.ndarray, direction: np.ndarray,
                     cam_roles: list[np.ndarray], gains: list) -> np.ndarray:
    """dq (N, a) rad per unit of a shift of the suspension point along direction (N, 3) (m per unit):
    every camera's hook and payload pixels move by dz_c = dz_c/dA direction, and dq = sum_c G_c dz_c."""
    step = FD_STEP_M / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)  # units, per frame
    dq = 0.0
    for c, G, _ in gains:
        dz = (h(x, A + direction * step, c, cam_roles[c]) - h(x, A, c, cam_roles[c])) / step  # (N, m_c)
        dq = dq + np.einsum("nam,nm->na", G, dz)
    return dq[:, :h.layout.n_angles]


def timing_std(h: MarkerProjector, x: np.ndarray, A: np.ndarray, A_rate: np.ndarray, cam_roles: list[np.ndarray],
               gains: list, clock_std_s: np.ndarray) -> np.ndarray:
    """Per-frame std (N, a) rad of the angles from the camera-to-platform clock's uncertainty.

    A clock error dt puts the log's suspension point A at A + A_rate dt, the same dt for every
    camera, so std = |dq / dt| clock_std_s (:func:`angles_per_shift` along A_rate). A (N, 3),
    A_rate (N, 3) m/s; clock_std_s (N,); gains: :func:`camera_gains` of the same frames.
    """
    return np.abs(angles_per_shift(h, x, A, A_rate, cam_roles, gains)) * clock_std_s[:, None]


def log_noise_std(h: MarkerProjector, x: np.ndarray, A: np.ndarray, dA: np.ndarray, cam_roles: list[np.ndarray],
                  gains: list, channel_std: np.ndarray, averaging: np.ndarray) -> np.ndarray:
    """Per-frame std (N, a) rad of the angles from the platform log's own noise.

    dA (N, 6, 3): the suspension point's shift per unit of each log channel (roll, pitch, yaw in
    rad; surge, sway, heave in m); channel_std (6,): the noise left in the log as the
    reconstruction reads it (PlatformLog.noise_as_camera_sees_it); averaging (N, a) in [0, 1]:
    what the smoother keeps of an error that changes from frame to frame like this noise
    (:func:`smoother_averaging`). Channels err independently.
    """
    var = np.zeros((len(x), h.layout.n_angles))
    for k in np.flatnonzero(channel_std > 0):
        var += (angles_per_shift(h, x, A, dA[:, k], cam_roles, gains) * channel_std[k]) ** 2
    return np.sqrt(var) * averaging


def smoother_averaging(gains: list, sigma_px: np.ndarray, filter_std: np.ndarray, correlated_frames: float) -> np.ndarray:
    """(N, a) in [0, 1]: how much of a per-frame error the smoother keeps, for an error that stays the
    same over ``correlated_frames`` frames: its own std against one frame's least-squares std,
    sqrt(sum_c sigma_c^2 diag(G_c G_c')), for white pixel noise, times sqrt(correlated_frames).
    filter_std (N, a) rad: the smoother's std of the angles (white pixel noise)."""
    single = np.sqrt(sum(sigma_px[c] ** 2 * np.einsum("nam,nam->na", G, G) for c, G, _ in gains))
    kept = filter_std / np.maximum(single[:, :filter_std.shape[1]], 1e-15) * np.sqrt(max(correlated_frames, 1.0))
    return np.clip(kept, 0.0, 1.0)
