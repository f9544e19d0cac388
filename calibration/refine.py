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

from calibration.boards import world_board_points
from calibration.io import CameraCalibration
from pipeline.model.geometry import rig_points
from pipeline.platform_log import PlatformLog, read_platform_log
from pipeline.reconstruct_inputs import measurement_rows, pixel_noise_guess
from pipeline.session import Session
from pipeline.ukf_model import ROLES, initial_angles, sphere_image_centre

log = logging.getLogger(__name__)

MAX_FRAMES = 200  # frames (time instants) used; evenly spread over the record
MIN_FRAMES = 20  # fewer usable frames: skipped
MIN_HOOK_SPREAD_M = 0.03  # rms spread of the hook positions; below it the rig is one point, no geometry
LOSS_SCALE_PX = 2.5  # Cauchy scale: a mis-identified blob's pull fades beyond this
OUTLIER_PX = 3 * LOSS_SCALE_PX  # the reported RMS leaves out marker errors beyond this (counted apart)
BOARD_SIGMA_FLOOR_PX = 0.25  # corner noise assumed at least this (a PnP RMS understates it)
DEFAULT_PRIOR = (0.2, 0.01)  # deg, m: pose prior when the pose did not come from a board image
MIN_EFFECT_PX = 0.3  # a refinement moving no camera's image of the rig by more is within the tracker's
#                     own sub-pixel biases (free_swing: 0.09 px on the payload): the board poses are kept
MAX_CHANGE = (5.0, 0.3)  # deg, m: a larger change is not trusted; the board calibrations are kept
MAX_EVALUATIONS = 100  # Gauss-Newton converges in ~10 from the ray-cast start; this bounds a bad case
REST_TOLERANCE = (np.radians(0.05), 1e-3)  # rad, m: a platform log within this is a platform at rest


@dataclass
class RefinementResult:
    """Refined calibrations (intrinsics unchanged) with the report in ``.extra["refinement"]``."""

    calibrations: dict[str, CameraCalibration]
    status: str  # ok | skipped | rejected | failed
    reason: str = ""
    report: dict = field(default_factory=dict)


@dataclass
class _Prior:
    """Pose prior of one camera: the board's world corners (B, 3) seen at board_uv (B, 2), or a
    diagonal prior of sigma_rot (rad) on the rotation and sigma_pos (m) on the camera centre."""

    board_W: np.ndarray | None = None
    board_uv: np.ndarray | None = None
    sigma_px: float = BOARD_SIGMA_FLOOR_PX
    sigma_rot: float = np.radians(DEFAULT_PRIOR[0])
    sigma_pos: float = DEFAULT_PRIOR[1]

    @property
    def size(self) -> int:
        return 6 if self.board_W is None else self.board_W.size // 3 * 2

    def residuals(self, delta: np.ndarray, cal: CameraCalibration) -> np.ndarray:
        """Whitened prior residuals (size,) of the pose delta (6,) that gives ``cal``."""
        if self.board_W is None:
            return np.concatenate([delta[:3] / self.sigma_rot, delta[3:] / self.sigma_pos])
        return ((cal.project(self.board_W) - self.board_uv) / self.sigma_px).ravel()

    def to_json(self) -> dict:
        if self.board_W is None:
            return {"kind": "diagonal", "rotation_deg": float(np.degrees(self.sigma_rot)),
                    "position_m": self.sigma_pos}
        return {"kind": "board", "corners": len(self.board_W), "sigma_px": self.sigma_px}


@dataclass
class _Problem:
    """The bundle: C cameras, G frames, n observations (one marker in one camera frame).

    obs_cam, obs_group, obs_role (n,) int; obs_uv (n, 2) px; obs_dt (n,) s from the frame's time;
    radius (n,) m; qd (G, n_angles) rad/s, fixed rates that carry q to obs_dt; sigma (C,) px.
    """

    cameras: list[str]
    base: list[CameraCalibration]
    priors: list[_Prior]
    A: np.ndarray
    L1: float
    L2: float | None
    n_angles: int
    obs_cam: np.ndarray
    obs_group: np.ndarray
    obs_role: np.ndarray
    obs_uv: np.ndarray
    obs_dt: np.ndarray
    radius: np.ndarray
    qd: np.ndarray
    sigma: np.ndarray
    q0: np.ndarray  # (G, n_angles) initial angles

    @property
    def n_pose(self) -> int:
        return 6 * len(self.cameras)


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
    prob, reason = _build_problem(session, tracks, calibrations, platform_log)
    if prob is None:
        return _unchanged(calibrations, "skipped", reason)
    try:
        before, q_fixed = _solve_angles(prob)
        x, cost = _solve_all(prob, q_fixed)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _unchanged(calibrations, "failed", f"least squares failed: {exc}")
    return _result(prob, calibrations, x, before, cost)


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


# ---------------------------------------------------------------------------- the problem
def _build_problem(session, tracks, calibrations, platform_log):
    """(_Problem, "") or (None, the reason the refinement cannot help)."""
    if platform_log is not None and not _at_rest(platform_log):
        return None, "the platform moves (platform log) and A(t) is not known before alignment"
    cameras = list(calibrations)
    if tracks is None or len(tracks) == 0:
        return None, "no tracks"
    rows = measurement_rows(session, tracks, cameras, use_pivot=session.marker("pivot") is not None)
    if not session.rig.is_double:
        rows = rows[rows["role"] != 1]
    if not (rows["role"] == 0).any():
        return None, "no usable hook measurement (status ok)"
    groups = _select_frames(rows, session.frame_interval_s, len(cameras))
    n_frames = groups["group"].nunique()
    if n_frames < MIN_FRAMES:
        # one camera alone has no redundancy: each frame's angles absorb its hook and payload pixels
        return None, (f"only {n_frames} frames with the hook seen by two or more cameras at once "
                      f"(at least {MIN_FRAMES} needed)")
    prob = _assemble(session, rows, groups, cameras, calibrations)
    spread = _hook_spread(prob)
    if spread < MIN_HOOK_SPREAD_M:
        return None, f"the hook hardly moved ({spread * 100:.1f} cm rms): too little geometry"
    return prob, ""


def _at_rest(platform_log: PlatformLog) -> bool:
    angles = np.concatenate([platform_log.roll, platform_log.pitch, platform_log.yaw])
    shifts = np.concatenate([platform_log.surge, platform_log.sway, platform_log.heave])
    return bool(np.ptp(angles) <= REST_TOLERANCE[0] and np.ptp(shifts) <= REST_TOLERANCE[1])


def _select_frames(rows: pd.DataFrame, interval: float, n_cameras: int) -> pd.DataFrame:
    """Frames of the camera with most hook rows, each with every camera's nearest frame.

    Returns one row per (group, cam): group, cam, frame, dt (s, that frame's time minus the
    group's). Only frames seen by two or more cameras; those seen by the most are preferred;
    at most MAX_FRAMES, evenly spread.
    """
    hook = rows[rows["role"] == 0].drop_duplicates(["cam", "frame"])
    ref = int(hook["cam"].value_counts().idxmax())
    ref_rows = hook[hook["cam"] == ref]
    t_ref = ref_rows["t_s"].to_numpy(float)
    parts = [pd.DataFrame({"ref_frame": ref_rows["frame"].to_numpy(), "cam": ref,
                           "frame": ref_rows["frame"].to_numpy(), "dt": 0.0})]
    for cam in range(n_cameras):
        other = hook[hook["cam"] == cam].sort_values("t_s")
        if cam == ref or other.empty:
            continue
        t_o = other["t_s"].to_numpy(float)
        hi = np.clip(np.searchsorted(t_o, t_ref), 0, len(t_o) - 1)
        lo = np.maximum(hi - 1, 0)
        j = np.where(np.abs(t_o[hi] - t_ref) < np.abs(t_o[lo] - t_ref), hi, lo)
        dt = t_o[j] - t_ref
        near = np.abs(dt) <= 0.5 * interval  # a frame further away belongs to another instant
        parts.append(pd.DataFrame({"ref_frame": ref_rows["frame"].to_numpy()[near], "cam": cam,
                                   "frame": other["frame"].to_numpy()[j[near]], "dt": dt[near]}))
    links = pd.concat(parts, ignore_index=True)
    seen = links.groupby("ref_frame")["cam"].nunique()
    best = seen[(seen == seen.max()) & (seen >= 2)].index.to_numpy()
    pool = best if len(best) >= MIN_FRAMES else seen[seen >= 2].index.to_numpy()
    chosen = pool[np.unique(np.linspace(0, len(pool) - 1, min(MAX_FRAMES, len(pool))).round().astype(int))]
    links = links[links["ref_frame"].isin(chosen)].copy()
    links["group"] = np.searchsorted(chosen, links["ref_frame"].to_numpy())
    links.attrs["ref_cam"] = ref
    return links


def _assemble(session, rows, links, cameras, calibrations) -> _Problem:
    """Observations of the chosen frames, per-camera noise and priors, initial angles."""
    rig = session.rig
    obs = rows.merge(links[["cam", "frame", "group", "dt"]], on=["cam", "frame"])
    radii = {ROLES.index(m.role): m.radius_m for m in session.markers if m.role in ROLES}
    double = rig.is_double and (obs["role"] == 1).any()
    base = [calibrations[c] for c in cameras]
    prob = _Problem(
        cameras=cameras, base=base, priors=[_prior(session, c, calibrations[c]) for c in cameras],
        A=np.asarray(rig.suspension_point_m, float), L1=rig.main_cable_m, L2=rig.link_cable_m if double else None,
        n_angles=4 if double else 2, obs_cam=obs["cam"].to_numpy(int), obs_group=obs["group"].to_numpy(int),
        obs_role=obs["role"].to_numpy(int), obs_uv=obs[["u_px", "v_px"]].to_numpy(float),
        obs_dt=obs["dt"].to_numpy(float), radius=obs["role"].map(radii).fillna(0.0).to_numpy(float),
        qd=np.zeros((0, 0)), sigma=pixel_noise_guess(rows, len(cameras)), q0=np.zeros((0, 0)))
    prob.q0 = _initial_q(prob, rows, links)
    prob.qd = _initial_rates(prob, rows, links) if np.any(prob.obs_dt != 0) else np.zeros_like(prob.q0)
    return prob


def _prior(session: Session, name: str, cal: CameraCalibration) -> _Prior:
    """The board prior when this pose came from a board image, else the documented default."""
    cam = next((c for c in session.cameras if c.name == name), None)
    rms = cal.extra.get("quality", {}).get("extrinsics_rms_px")
    if cam is None or rms is None or cam.board_origin_m is None:
        return _Prior()
    board_W = world_board_points(session.board, cam.board_origin_m, cam.board_x_axis, cam.board_y_axis)
    return _Prior(board_W=board_W, board_uv=cal.project(board_W), sigma_px=max(float(rms), BOARD_SIGMA_FLOOR_PX))


def _ray_cast(prob: _Problem, rows: pd.DataFrame, cam: int, frame: int) -> np.ndarray | None:
    """Angles (n_angles,) from one camera frame's hook (and payload) pixels, None without a hook."""
    sub = rows[(rows["cam"] == cam) & (rows["frame"] == frame)]
    uv = {int(r): g[["u_px", "v_px"]].to_numpy(float)[0] for r, g in sub.groupby("role")}
    if 0 not in uv:
        return None
    q, _ = initial_angles(prob.base[cam], uv[0], uv.get(1) if prob.L2 is not None else None, prob.A,
                          prob.L1, prob.L2)
    return q[: prob.n_angles]


def _initial_q(prob: _Problem, rows: pd.DataFrame, links: pd.DataFrame) -> np.ndarray:
    """(G, n_angles): ray-sphere angles from the reference camera of each frame."""
    ref = links[links["cam"] == links.attrs["ref_cam"]].sort_values("group")
    return np.array([_ray_cast(prob, rows, int(r.cam), int(r.frame)) for r in ref.itertuples()])


def _initial_rates(prob: _Problem, rows: pd.DataFrame, links: pd.DataFrame) -> np.ndarray:
    """(G, n_angles) rad/s by central differences of the reference camera's ray-cast angles;
    they only carry q over the fraction of a frame between unsynchronised cameras."""
    ref_cam = links.attrs["ref_cam"]
    ref = links[links["cam"] == ref_cam].sort_values("group")
    times = rows[rows["cam"] == ref_cam].drop_duplicates("frame").set_index("frame")["t_s"]
    qd = np.zeros_like(prob.q0)
    for g, r in enumerate(ref.itertuples()):
        ends = [(_ray_cast(prob, rows, ref_cam, int(r.frame) + s), int(r.frame) + s) for s in (-1, 1)]
        if all(q is not None for q, _ in ends):
            qd[g] = (ends[1][0] - ends[0][0]) / (times[ends[1][1]] - times[ends[0][1]])
    return qd


def _hook_spread(prob: _Problem) -> float:
    """RMS distance (m) of the initial hook positions from their mean."""
    q = np.zeros((len(prob.q0), 4))
    q[:, :2] = prob.q0[:, :2]
    M, _ = rig_points(prob.A, q, prob.L1)
    return float(np.sqrt(np.sum(np.var(M, axis=0))))


# ---------------------------------------------------------------------------- the model
def _moved(cal: CameraCalibration, delta: np.ndarray) -> CameraCalibration:
    """``cal`` rotated by delta[:3] (rad, camera frame: R = R(delta) R0) with its centre moved by
    delta[3:] (m, world frame); the centre, not tvec, so a rotation leaves the camera in place."""
    R = cv2.Rodrigues(np.asarray(delta[:3], float))[0] @ cal.R
    centre = cal.centre_W + delta[3:]
    return dataclasses.replace(cal, rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ centre, extra=dict(cal.extra))


def _unpack(x: np.ndarray, prob: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (6 C + G n_angles,) -> pose deltas (C, 6), angles (G, n_angles)."""
    return x[: prob.n_pose].reshape(-1, 6), x[prob.n_pose:].reshape(-1, prob.n_angles)


def _reprojection(prob: _Problem, cals: list[CameraCalibration], q: np.ndarray) -> np.ndarray:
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


def _residuals(x: np.ndarray, prob: _Problem) -> np.ndarray:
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


def _sparsity(prob: _Problem) -> lil_matrix:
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
def _solve_angles(prob: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Angles with the board poses held: (per-camera marker RMS (C,) px, q (G, n_angles))."""
    S = _sparsity(prob).tocsc()[:, prob.n_pose:]
    fixed = np.zeros(prob.n_pose)
    sol = least_squares(lambda q: _residuals(np.concatenate([fixed, q]), prob), prob.q0.ravel(),
                        jac_sparsity=S, x_scale="jac", method="trf", max_nfev=MAX_EVALUATIONS)
    q = sol.x.reshape(prob.q0.shape)
    return _camera_rms(prob, prob.base, q)[0], q


def _solve_all(prob: _Problem, q: np.ndarray) -> tuple[np.ndarray, float]:
    """Pose deltas and angles together; returns the parameters and the final cost."""
    x0 = np.concatenate([np.zeros(prob.n_pose), q.ravel()])
    sol = least_squares(_residuals, x0, args=(prob,), jac_sparsity=_sparsity(prob), x_scale="jac",
                        method="trf", max_nfev=MAX_EVALUATIONS)
    log.info("refine: %d parameters, %d residuals, cost %.4g -> %.4g in %d evaluations (%s)", len(x0),
             len(sol.fun), 0.5 * np.sum(_residuals(x0, prob) ** 2), sol.cost, sol.nfev, sol.message)
    return sol.x, float(sol.cost)


def _camera_rms(prob: _Problem, cals: list[CameraCalibration], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C,) RMS pixel error of each camera's marker observations within OUTLIER_PX (NaN for a camera
    without any), and (C,) the number of observations beyond it (mis-identified blobs)."""
    sq = np.sum(_reprojection(prob, cals, q) ** 2, axis=1)
    inlier = sq <= OUTLIER_PX**2
    rms = [np.sqrt(np.mean(sq[(prob.obs_cam == c) & inlier])) if np.any((prob.obs_cam == c) & inlier) else np.nan
           for c in range(len(cals))]
    return np.array(rms), np.array([np.sum((prob.obs_cam == c) & ~inlier) for c in range(len(cals))])


def _result(prob: _Problem, calibrations, x: np.ndarray, before: np.ndarray, cost: float) -> RefinementResult:
    """Refined calibrations with their reports; a change beyond MAX_CHANGE keeps the board poses."""
    deltas, q = _unpack(x, prob)
    moved = [_moved(c, d) for c, d in zip(prob.base, deltas)]
    after, outliers = _camera_rms(prob, moved, q)
    rot = np.degrees(np.linalg.norm(deltas[:, :3], axis=1))
    shift = np.array([np.linalg.norm(m.centre_W - b.centre_W) for m, b in zip(moved, prob.base)])
    image = np.linalg.norm(_reprojection(prob, moved, q) - _reprojection(prob, prob.base, q), axis=1)
    image = np.array([image[prob.obs_cam == c].max(initial=0.0) for c in range(len(moved))])
    status, reason = "ok", ""
    if np.any(rot > MAX_CHANGE[0]) or np.any(shift > MAX_CHANGE[1]):
        status, reason = "rejected", (f"pose change up to {rot.max():.2f} deg / {shift.max():.3f} m exceeds "
                                      f"{MAX_CHANGE[0]} deg / {MAX_CHANGE[1]} m: tracks or rig keys suspect")
    elif np.all(image < MIN_EFFECT_PX):
        status, reason = "skipped", (f"the board poses already agree with the rig: refining would move its "
                                     f"image by at most {image.max():.2f} px (< {MIN_EFFECT_PX} px)")
    if status != "ok":
        _log_unchanged(status, reason)
    common = {"status": status, "reason": reason, "frames_used": len(prob.q0), "cost": cost,
              "loss": f"cauchy, scale {LOSS_SCALE_PX} px"}
    cals = {}
    for c, name in enumerate(prob.cameras):
        report = {**common, "applied": status == "ok", "rotation_change_deg": float(rot[c]),
                  "centre_change_m": float(shift[c]), "image_change_px": float(image[c]),
                  "rms_before_px": _finite(before[c]), "rms_after_px": _finite(after[c]),
                  "observations": int(np.sum(prob.obs_cam == c)), "outliers": int(outliers[c]),
                  "pixel_sigma_px": float(prob.sigma[c]),
                  "prior": prob.priors[c].to_json()}
        cals[name] = _with_report(calibrations[name], report, deltas[c] if status == "ok" else None)
        log.info("refine %s (%s): rotation %.3f deg, centre %.4f m, rig image %.2f px, marker RMS %.3f -> %.3f px "
                 "(%d observations)", name, status, rot[c], shift[c], image[c], before[c], after[c],
                 report["observations"])
    return RefinementResult(cals, status, reason, common)


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
