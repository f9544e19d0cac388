"""Rig-constrained refinement of the cameras' world poses from the tracked markers.

One board image per camera fixes its world pose only as well as that board is seen: a
small, far or face-on board leaves a pose a few centimetres off, which the cameras then
disagree about. The rig itself is a calibration object: the hook lies at L1 from the known
suspension point A, the payload at L2 below the hook. A small bundle adjustment solves for
6 pose deltas per camera and the swing angles q of up to MAX_FRAMES frames from the marker
pixels. The rig constraints fix the cameras' poses relative to the rig but leave a common
rotation about A free (it changes every q the same way), so each camera's board image,
kept as a prior, fixes that gauge. docs/calibration.md ("Rig-constrained refinement") has
the model, the priors and the checks.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from calibration.io import CameraCalibration
from calibration.refine_cov import Linearised, angle_variances, error_sources, refined_pose_covariances
from calibration.refine_problem import Problem, build_problem
from pipeline.model.geometry import rig_points
from pipeline.platform_log import PlatformLog, read_platform_log
from pipeline.reconstruct_std import parameter_cov
from pipeline.session import Session
from pipeline.ukf_model import sphere_image_centre

log = logging.getLogger(__name__)

LOSS_SCALE_PX = 2.5  # Cauchy scale: a mis-identified blob's pull fades beyond this
OUTLIER_PX = 3 * LOSS_SCALE_PX  # the reported RMS leaves out marker errors beyond this (counted apart)
MIN_EFFECT_PX = 0.3  # a refinement moving no camera's image of the rig by more is within the tracker's
#                     own sub-pixel biases (free_swing: 0.09 px on the payload): the board poses are kept
CONSISTENT_FACTOR = 5.0  # board poses whose marker RMS is within this many times the tracking noise are kept:
#   the refinement cannot tell their pose error from the intrinsics' error and the tracker's
#   sub-pixel biases. On eight 12 s free-swing sessions (benchmarks/bench_honesty.py) good
#   board poses left 1.5-3.6x the noise, and the refinement, applied four times, made theta1
#   2-3.6x worse every time; the earlier bad board poses it repaired left 8.2x.
TRACKER_BIAS_PX = 0.05  # the tracker's sub-pixel biases, which do not shrink with its noise (0.03-0.05 px rms
#   per track on sea5, benchmarks/diag_track_lag.py): the consistency above is judged against
#   hypot(noise, bias). On lossless PNG the noise is 0.01-0.02 px, and 5x that alone called
#   0.11-0.15 px board poses inconsistent; refined, theta1's error went 0.02 -> 0.10 deg.
MAX_CHANGE = (5.0, 0.3)  # deg, m: a larger change is not trusted; the board calibrations are kept
MAX_EVALUATIONS = 100  # Gauss-Newton converges in ~10 from the ray-cast start; this bounds a bad case


@dataclass
class RefinementResult:
    """Refined calibrations (intrinsics unchanged) with the report in ``.extra["refinement"]``."""

    calibrations: dict[str, CameraCalibration]
    status: str  # ok | skipped | rejected | failed
    reason: str = ""
    report: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------- entry point
def refine_extrinsics(session: Session, tracks: pd.DataFrame, calibrations: dict[str, CameraCalibration],
                      platform_log: PlatformLog | None = None) -> RefinementResult:
    """Refine every camera's rvec/tvec on the tracked hook, payload (and pivot) markers.

    tracks: tracks.csv columns; calibrations: the board calibrations. Never raises on bad
    data: a refinement that cannot help returns the input poses with status "skipped"
    (or "rejected"/"failed") and the reason, logged and in every calibration's report.
    """
    if platform_log is None and session.platform.log is not None and session.platform.log.exists():
        platform_log = read_platform_log(session.platform.log)
    prob, reason = build_problem(session, tracks, calibrations, platform_log)
    if prob is None:
        return _unchanged(calibrations, "skipped", reason)
    try:
        before, q_fixed = _solve_angles(prob)
        x, cost, jac = _solve_all(prob, q_fixed)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _unchanged(calibrations, "failed", f"least squares failed: {exc}")
    return _result(prob, calibrations, x, before, cost, jac)


def _log_unchanged(status: str, reason: str) -> None:
    """A skipped refinement is routine (info); a rejected or failed one is worth a warning."""
    level = logging.INFO if status == "skipped" else logging.WARNING
    log.log(level, "refine: %s: %s; the board calibrations are used", status, reason)


def _unchanged(calibrations: dict[str, CameraCalibration], status: str, reason: str) -> RefinementResult:
    _log_unchanged(status, reason)
    report = {"status": status, "reason": reason}
    cals = {name: _with_report(cal, {**report, "rotation_change_deg": 0.0, "centre_change_m": 0.0})
            for name, cal in calibrations.items()}
    return RefinementResult(cals, status, reason, report)


def _with_report(cal: CameraCalibration, report: dict, delta: np.ndarray | None = None) -> CameraCalibration:
    out = dataclasses.replace(cal) if delta is None else _moved(cal, delta)
    out.extra = {**cal.extra, "refinement": report}
    return out


def _moved(cal: CameraCalibration, delta: np.ndarray) -> CameraCalibration:
    """``cal`` rotated by delta[:3] (rad, camera frame: R = R(delta) R0) with its centre moved by
    delta[3:] (m, world frame); the centre, not tvec, so a rotation leaves the camera in place."""
    R = cv2.Rodrigues(np.asarray(delta[:3], float))[0] @ cal.R
    centre = cal.centre_W + delta[3:]
    return dataclasses.replace(cal, rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ centre, extra=dict(cal.extra))


def _unpack(x: np.ndarray, prob: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (6 C + G n_angles,) -> pose deltas (C, 6), angles (G, n_angles)."""
    return x[: prob.n_pose].reshape(-1, 6), x[prob.n_pose:].reshape(-1, prob.n_angles)


def _reprojection(prob: Problem, cals: list[CameraCalibration], q: np.ndarray) -> np.ndarray:
    """Pixel errors (n, 2) of every observation: predicted apparent sphere centre - tracked."""
    q4 = np.zeros((len(prob.obs_group), 4))
    q4[:, : prob.n_angles] = q[prob.obs_group] + prob.obs_dt[:, None] * prob.qd[prob.obs_group]
    M, K = rig_points(prob.A, q4, prob.L1, prob.L2)
    P = np.stack([M, K, np.broadcast_to(prob.A, M.shape)], axis=1)[np.arange(len(q4)), prob.obs_role]
    err = np.zeros_like(prob.obs_uv)
    for c, cal in enumerate(cals):
        i = prob.obs_cam == c
        if i.any():
            err[i] = cal.project(sphere_image_centre(cal.R, np.asarray(cal.tvec, float), P[i], prob.radius[i])) \
                - prob.obs_uv[i]
    return err


def _residuals(x: np.ndarray, prob: Problem) -> np.ndarray:
    """All residuals in pixels of the median camera's noise: markers (robust), then each camera's prior.

    The robust loss is applied here, to each marker's 2-vector error e: scaled to length
    sqrt(rho(|e|^2)) with Cauchy's rho(s) = f^2 log(1 + s / f^2), so that the priors stay
    quadratic (least_squares' own loss would soften them too and let the gauge drift). Cauchy,
    not soft_l1: a frame has only 2 redundant payload coordinates with two cameras, and
    soft_l1's constant pull of an 11 px outlier spreads px-sized errors over its frame.
    """
    deltas, q = _unpack(x, prob)
    cals = [_moved(c, d) for c, d in zip(prob.base, deltas)]
    ref = float(np.median(prob.sigma))
    marker = _reprojection(prob, cals, q) * (ref / prob.sigma[prob.obs_cam])[:, None]
    sq = np.sum(marker**2, axis=1)
    rho = LOSS_SCALE_PX**2 * np.log1p(sq / LOSS_SCALE_PX**2)
    marker *= np.sqrt(rho / np.maximum(sq, 1e-300))[:, None]
    priors = [p.residuals(d, cal) * ref for p, d, cal in zip(prob.priors, deltas, cals)]
    return np.concatenate([marker.ravel(), *priors])


def _sparsity(prob: Problem) -> lil_matrix:
    """Jacobian structure: a marker row depends on its camera's pose and its frame's angles (the
    hook on theta1, psi1 only), a prior row on its camera's pose."""
    n_obs = len(prob.obs_cam)
    rows = 2 * n_obs + sum(p.size for p in prob.priors)
    S = lil_matrix((rows, prob.n_pose + len(prob.q0) * prob.n_angles), dtype=int)
    for i, (c, g, r) in enumerate(zip(prob.obs_cam, prob.obs_group, prob.obs_role)):
        n_q = {0: 2, 1: prob.n_angles, 2: 0}[int(r)]
        q_col = prob.n_pose + g * prob.n_angles
        for k in (2 * i, 2 * i + 1):
            S[k, 6 * c: 6 * c + 6] = 1
            S[k, q_col: q_col + n_q] = 1
    start = 2 * n_obs
    for c, p in enumerate(prob.priors):
        S[start: start + p.size, 6 * c: 6 * c + 6] = 1
        start += p.size
    return S


# ---------------------------------------------------------------------------- solving
def _solve_angles(prob: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Angles with the board poses held: (per-camera marker RMS (C,) px, q (G, n_angles))."""
    S = _sparsity(prob).tocsc()[:, prob.n_pose:]
    fixed = np.zeros(prob.n_pose)
    sol = least_squares(lambda q: _residuals(np.concatenate([fixed, q]), prob), prob.q0.ravel(),
                        jac_sparsity=S, x_scale="jac", method="trf", max_nfev=MAX_EVALUATIONS)
    q = sol.x.reshape(prob.q0.shape)
    return _camera_rms(prob, prob.base, q)[0], q


def _solve_all(prob: Problem, q: np.ndarray) -> tuple[np.ndarray, float, object]:
    """Pose deltas and angles together; returns the parameters, the final cost and the Jacobian there."""
    x0 = np.concatenate([np.zeros(prob.n_pose), q.ravel()])
    sol = least_squares(_residuals, x0, args=(prob,), jac_sparsity=_sparsity(prob), x_scale="jac",
                        method="trf", max_nfev=MAX_EVALUATIONS)
    log.info("refine: %d parameters, %d residuals, cost %.4g -> %.4g in %d evaluations (%s)", len(x0),
             len(sol.fun), 0.5 * np.sum(_residuals(x0, prob) ** 2), sol.cost, sol.nfev, sol.message)
    return sol.x, float(sol.cost), sol.jac


def _camera_rms(prob: Problem, cals: list[CameraCalibration], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C,) RMS pixel error of each camera's marker observations within OUTLIER_PX (NaN for a camera
    without any), and (C,) the number of observations beyond it (mis-identified blobs)."""
    sq = np.sum(_reprojection(prob, cals, q) ** 2, axis=1)
    inlier = sq <= OUTLIER_PX**2
    rms = [np.sqrt(np.mean(sq[(prob.obs_cam == c) & inlier])) if np.any((prob.obs_cam == c) & inlier) else np.nan
           for c in range(len(cals))]
    return np.array(rms), np.array([np.sum((prob.obs_cam == c) & ~inlier) for c in range(len(cals))])


def refinement_verdict(rot_deg: np.ndarray, shift_m: np.ndarray, before_px: np.ndarray, sigma_px: np.ndarray,
                       image_px: np.ndarray, angle_std_deg: tuple[float, float] = (np.inf, 0.0)) -> tuple[str, str]:
    """(status, reason) of a refinement from its per-camera (C,) figures: pose change, marker RMS
    before, tracking noise and largest change of the rig's image; angle_std_deg: the angles' predicted
    rms std (refined, board poses held; refine_cov.angle_variances). "ok" applies it."""
    if np.any(rot_deg > MAX_CHANGE[0]) or np.any(shift_m > MAX_CHANGE[1]):
        return "rejected", (f"pose change up to {rot_deg.max():.2f} deg / {shift_m.max():.3f} m exceeds "
                            f"{MAX_CHANGE[0]} deg / {MAX_CHANGE[1]} m: tracks or rig keys suspect")
    refined_std, board_std = angle_std_deg
    if np.all(before_px <= CONSISTENT_FACTOR * np.hypot(sigma_px, TRACKER_BIAS_PX)) and refined_std >= board_std:
        return "skipped", ("the board poses already explain the markers: their RMS "
                           f"({', '.join(f'{b:.3f}' for b in before_px)} px) is within {CONSISTENT_FACTOR:g}x "
                           f"the tracking noise and the tracker's {TRACKER_BIAS_PX} px biases, and the angles' "
                           f"predicted std would be {refined_std:.3f} deg refined against {board_std:.3f} held")
    if np.all(image_px < MIN_EFFECT_PX):
        return "skipped", (f"the board poses already agree with the rig: refining would move its "
                           f"image by at most {image_px.max():.2f} px (< {MIN_EFFECT_PX} px)")
    return "ok", ""


def _result(prob: Problem, calibrations, x: np.ndarray, before: np.ndarray, cost: float, jac) -> RefinementResult:
    """Refined calibrations with their reports; a change beyond MAX_CHANGE keeps the board poses."""
    deltas, q = _unpack(x, prob)
    moved = [_moved(c, d) for c, d in zip(prob.base, deltas)]
    after, outliers = _camera_rms(prob, moved, q)
    rot = np.degrees(np.linalg.norm(deltas[:, :3], axis=1))
    shift = np.array([np.linalg.norm(m.centre_W - b.centre_W) for m, b in zip(moved, prob.base)])
    image = np.linalg.norm(_reprojection(prob, moved, q) - _reprojection(prob, prob.base, q), axis=1)
    image = np.array([image[prob.obs_cam == c].max(initial=0.0) for c in range(len(moved))])
    sources = error_sources(prob, x, _residuals, TRACKER_BIAS_PX)
    board_covs = [parameter_cov(cal, p.board_W) for cal, p in zip(prob.base, prob.priors)]
    lin = Linearised.at(jac)
    angle_std = tuple(float(np.degrees(np.sqrt(v))) for v in angle_variances(prob, x, lin, sources, board_covs, _moved))
    status, reason = refinement_verdict(rot, shift, before, prob.sigma, image, angle_std)
    if status != "ok":
        _log_unchanged(status, reason)
    common = {"status": status, "reason": reason, "frames_used": len(prob.q0), "cost": cost,
              "loss": f"cauchy, scale {LOSS_SCALE_PX} px", "angle_std_refined_deg": angle_std[0],
              "angle_std_board_deg": angle_std[1]}
    covs = refined_pose_covariances(prob, x, lin, sources, _moved) if status == "ok" else None
    cals = {}
    for c, name in enumerate(prob.cameras):
        report = {**common, "applied": status == "ok", "rotation_change_deg": float(rot[c]),
                  "centre_change_m": float(shift[c]), "image_change_px": float(image[c]),
                  "rms_before_px": _finite(before[c]), "rms_after_px": _finite(after[c]),
                  "observations": int(np.sum(prob.obs_cam == c)), "outliers": int(outliers[c]),
                  "pixel_sigma_px": float(prob.sigma[c]),
                  "prior": prob.priors[c].to_json()}
        if covs is not None:  # what the angles' std and the error budget then take for this pose
            own = covs[c][c]
            report["pose_cov"], report["pose_intrinsics_cov"] = own[:, :6].tolist(), own[:, 6:].tolist()
            report["cross_cov"] = {other: covs[c][d].tolist() for d, other in enumerate(prob.cameras) if d != c}
        cals[name] = _with_report(calibrations[name], report, deltas[c] if status == "ok" else None)
        log.info("refine %s (%s): rotation %.3f deg, centre %.4f m, rig image %.2f px, marker RMS %.3f -> %.3f px "
                 "(%d observations)", name, status, rot[c], shift[c], image[c], before[c], after[c],
                 report["observations"])
    return RefinementResult(cals, status, reason, common)


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
