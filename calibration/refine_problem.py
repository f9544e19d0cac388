"""The refinement's least-squares problem, built from the tracks: which frames, the
observations, the per-camera pose priors and the starting angles (calibration/refine.py
solves it; docs/calibration.md, "Rig-constrained refinement")."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from calibration.boards import world_board_points
from calibration.io import CameraCalibration
from pipeline.model.geometry import rig_points
from pipeline.platform_log import PlatformLog
from pipeline.reconstruct_inputs import measurement_rows, pixel_noise_guess
from pipeline.reconstruct_std import stated_exact
from pipeline.session import Session
from pipeline.ukf_model import ROLES, initial_angles

log = logging.getLogger("calibration.refine")

MAX_FRAMES = 200  # frames (time instants) used; evenly spread over the record
MIN_FRAMES = 20  # fewer usable frames: skipped
MIN_HOOK_SPREAD_M = 0.03  # rms spread of the hook positions; below it the rig is one point, no geometry
BOARD_SIGMA_FLOOR_PX = 0.25  # corner noise assumed at least this (a PnP RMS understates it)
DEFAULT_PRIOR = (0.2, 0.01)  # deg, m: pose prior when the pose did not come from a board image
EXACT_PRIOR = (1e-4, 1e-5)  # deg, m: a calibration stating itself exact (rms_px 0, no std) is held
REST_TOLERANCE = (np.radians(0.05), 1e-3)  # rad, m: a platform log within this is a platform at rest


@dataclass
class Prior:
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
class Problem:
    """The bundle: C cameras, G frames, n observations (one marker in one camera frame).

    obs_cam, obs_group, obs_role (n,) int; obs_uv (n, 2) px; obs_dt (n,) s from the frame's time;
    radius (n,) m; qd (G, n_angles) rad/s, fixed rates that carry q to obs_dt; sigma (C,) px.
    """

    cameras: list[str]
    base: list[CameraCalibration]
    priors: list[Prior]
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


def build_problem(session, tracks, calibrations, platform_log):
    """(Problem, "") or (None, the reason the refinement cannot help)."""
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


def _assemble(session, rows, links, cameras, calibrations) -> Problem:
    """Observations of the chosen frames, per-camera noise and priors, initial angles."""
    rig = session.rig
    obs = rows.merge(links[["cam", "frame", "group", "dt"]], on=["cam", "frame"])
    radii = {ROLES.index(m.role): m.radius_m for m in session.markers if m.role in ROLES}
    double = rig.is_double and (obs["role"] == 1).any()
    base = [calibrations[c] for c in cameras]
    prob = Problem(
        cameras=cameras, base=base, priors=[_prior(session, c, calibrations[c]) for c in cameras],
        A=np.asarray(rig.suspension_point_m, float), L1=rig.main_cable_m, L2=rig.link_cable_m if double else None,
        n_angles=4 if double else 2, obs_cam=obs["cam"].to_numpy(int), obs_group=obs["group"].to_numpy(int),
        obs_role=obs["role"].to_numpy(int), obs_uv=obs[["u_px", "v_px"]].to_numpy(float),
        obs_dt=obs["dt"].to_numpy(float), radius=obs["role"].map(radii).fillna(0.0).to_numpy(float),
        qd=np.zeros((0, 0)), sigma=pixel_noise_guess(rows, len(cameras)), q0=np.zeros((0, 0)))
    prob.q0 = _initial_q(prob, rows, links)
    prob.qd = _initial_rates(prob, rows, links) if np.any(prob.obs_dt != 0) else np.zeros_like(prob.q0)
    return prob


def _prior(session: Session, name: str, cal: CameraCalibration) -> Prior:
    """The board prior when this pose came from a board image, else the documented default; a
    calibration stating itself exact is held there (its angles' std takes it as exact)."""
    if stated_exact(cal):
        return Prior(sigma_rot=np.radians(EXACT_PRIOR[0]), sigma_pos=EXACT_PRIOR[1])
    cam = next((c for c in session.cameras if c.name == name), None)
    rms = cal.extra.get("quality", {}).get("extrinsics_rms_px")
    if cam is None or rms is None or cam.board_origin_m is None:
        return Prior()
    board_W = world_board_points(session.board, cam.board_origin_m, cam.board_x_axis, cam.board_y_axis)
    return Prior(board_W=board_W, board_uv=cal.project(board_W), sigma_px=max(float(rms), BOARD_SIGMA_FLOOR_PX))


def _ray_cast(prob: Problem, rows: pd.DataFrame, cam: int, frame: int) -> np.ndarray | None:
    """Angles (n_angles,) from one camera frame's hook (and payload) pixels, None without a hook."""
    sub = rows[(rows["cam"] == cam) & (rows["frame"] == frame)]
    uv = {int(r): g[["u_px", "v_px"]].to_numpy(float)[0] for r, g in sub.groupby("role")}
    if 0 not in uv:
        return None
    q, _ = initial_angles(prob.base[cam], uv[0], uv.get(1) if prob.L2 is not None else None, prob.A,
                          prob.L1, prob.L2)
    return q[: prob.n_angles]


def _initial_q(prob: Problem, rows: pd.DataFrame, links: pd.DataFrame) -> np.ndarray:
    """(G, n_angles): ray-sphere angles from the reference camera of each frame."""
    ref = links[links["cam"] == links.attrs["ref_cam"]].sort_values("group")
    return np.array([_ray_cast(prob, rows, int(r.cam), int(r.frame)) for r in ref.itertuples()])


def _initial_rates(prob: Problem, rows: pd.DataFrame, links: pd.DataFrame) -> np.ndarray:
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


def _hook_spread(prob: Problem) -> float:
    """RMS distance (m) of the initial hook positions from their mean."""
    q = np.zeros((len(prob.q0), 4))
    q[:, :2] = prob.q0[:, :2]
    M, _ = rig_points(prob.A, q, prob.L1)
    return float(np.sqrt(np.sum(np.var(M, axis=0))))


# ---------------------------------------------------------------------------- the model
