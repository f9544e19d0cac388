"""Inputs of the reconstruction filter: measurement groups, the event timeline, A(t), pixel noise.

Kept apart from pipeline/reconstruct.py, which runs the filter and formats its outputs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from pipeline.log_once import warn_once
from pipeline.model import params_from_session
from pipeline.model.metrics import natural_frequencies
from pipeline.model.geometry import ship_to_world
from pipeline.platform_log import PlatformLog, platform_time
from pipeline.session import Session
from pipeline.ukf_filter import Group
from pipeline.ukf_model import ROLES

log = logging.getLogger(__name__)

# a log gap whose fill, tried beside it, moves A by more than this angle of the main cable leaves its
# frames empty: beyond half the two-camera accuracy (0.05 of 0.1 deg) A(t) there is a guess
FILL_TOLERANCE_DEG = 0.05
# the spline through the log rings on past an untrusted fill's kink at its ends: samples left out beside it
SPLINE_RINGING_SAMPLES = 3
_TIME_DECIMALS = 7  # measurement and grid times closer than 0.1 us are one filter event
# a marker unseen by every camera for longer than this share of the rig's fastest swing period leaves its
# angles empty there: on an outside check's rig (fastest period 0.877 s) the filter bridged a payload hidden
# for 0.5 / 0.7 / 0.8 s to 0.27 / 0.41 / 0.23 deg rms (std 0.18 / 0.32 / 0.39), for 1 s to 4.4 deg (std 0.65)
MAX_BRIDGE_PERIODS = 1.0


@dataclass
class Timeline:
    """Filter events: times (E,) s; groups_at (E lists); grid_event (N,) event of each grid row."""

    times: np.ndarray
    groups_at: list
    groups: list
    grid_k: np.ndarray  # (N,) k of the nominal frame times: the frame counters when t_s = counter * interval
    grid_t: np.ndarray  # (N,) k * frame_interval_s
    grid_event: np.ndarray  # (N,)

    def grid_row(self, event: int, frame_interval_s: float) -> int:
        """The grid row nearest to an event's time."""
        return int(nominal_k(self.times[event], frame_interval_s)) - int(self.grid_k[0])

    def seen_rows(self, frame_interval_s: float, roles: tuple[int, ...] = (0, 1)) -> np.ndarray:
        """(N,) bool: some camera saw one of the markers ``roles`` (status ok) at this grid row's time; with
        the hook and payload, the contract's "measured", whether or not the filter then gated the pixels."""
        seen = np.zeros(len(self.grid_k), bool)
        for g in self.groups:
            if np.isin(g.roles, roles).any():
                seen[self.grid_row(g.event, frame_interval_s)] = True
        return seen

    def unbridged_rows(self, frame_interval_s: float, role: int, max_s: float) -> np.ndarray:
        """(N,) bool: grid rows inside a stretch of more than max_s in which no camera saw the marker
        ``role`` (the record's ends count as its edges); none when it was never seen (a single pendulum)."""
        seen_t = self.grid_t[self.seen_rows(frame_interval_s, (role,))]
        if seen_t.size == 0:
            return np.zeros(len(self.grid_t), bool)
        edges = np.r_[self.grid_t[0] - frame_interval_s, seen_t, self.grid_t[-1] + frame_interval_s]
        long = np.flatnonzero(np.diff(edges) - frame_interval_s > max_s)  # the unseen time between two sightings
        return np.any([(self.grid_t > edges[i]) & (self.grid_t < edges[i + 1]) for i in long], axis=0) \
            if long.size else np.zeros(len(self.grid_t), bool)


def unbridged_angles(timeline: Timeline, session: Session, n_angles: int) -> list[tuple[np.ndarray, list[int]]]:
    """(grid rows (N,) bool, angle columns) where a marker stayed unseen beyond MAX_BRIDGE_PERIODS of the rig's
    fastest swing, each warned of: the hook's stretches empty all the angles (the payload is measured from
    it), the payload's its own."""
    fastest_w = max(np.max(w) for w in natural_frequencies(params_from_session(session)).values())
    max_s = MAX_BRIDGE_PERIODS * 2 * np.pi / fastest_w
    out = []
    for role, cols in ((0, list(range(n_angles))), (1, [2, 3] if n_angles == 4 else [])):
        rows = timeline.unbridged_rows(session.frame_interval_s, role, max_s)
        if cols and rows.any():
            t = timeline.grid_t[rows]
            warn_once(log, ("unbridged", str(session.path), role, round(t[0], 3)),
                      "reconstruct: the %s was seen by no camera for more than %.2f s (%d frame times from %.3f to "
                      "%.3f s): its angles are left empty there, beyond what the filter can bridge",
                      ROLES[role], max_s, int(rows.sum()), t[0], t[-1])
            out.append((rows, cols))
    return out


def nominal_k(t_s, frame_interval_s: float):
    """k of the nominal frame time k * frame_interval_s nearest each t_s (int64, same shape): the frame
    counter when t_s = counter * interval, also where a camera's counters start elsewhere than its clock."""
    return np.rint(np.asarray(t_s, float) / frame_interval_s).astype(np.int64)


def measurement_rows(session: Session, tracks: pd.DataFrame, cameras: list[str], use_pivot: bool) -> pd.DataFrame:
    """Usable track rows with integer ``role`` and ``cam`` columns, sorted by time.

    Only status ok, finite pixels, calibrated cameras and the hook/payload (and pivot when
    ``use_pivot``) markers; platform markers are the alignment stage's business.
    """
    roles = {m.name: ROLES.index(m.role) for m in session.markers
             if m.role in ("hook", "payload") or (use_pivot and m.role == "pivot")}
    rows = tracks[(tracks["status"] == "ok") & tracks["marker"].isin(list(roles))
                  & tracks["camera"].isin(cameras)].copy()
    rows = rows[np.isfinite(rows[["u_px", "v_px", "t_s"]].to_numpy(float)).all(axis=1)]
    unknown = sorted(set(tracks["camera"]) - set(cameras))
    if unknown:
        log.warning("tracks from cameras without calibration ignored: %s", ", ".join(map(str, unknown)))
    rows["role"] = rows["marker"].map(roles).astype(int)
    rows["cam"] = rows["camera"].map({c: i for i, c in enumerate(cameras)}).astype(int)
    return rows.sort_values(["t_s", "cam", "frame", "role"], kind="stable").reset_index(drop=True)


PIVOT_MOVES_PX = 1.0  # a pivot image moving more than this (rms) says the platform moved


def pivot_is_observable(session: Session, tracks: pd.DataFrame, cameras: list[str]) -> bool:
    """True when at least two calibrated cameras track the pivot marker (status ok), so its offset
    dA (3,) can be a filter state. One camera sees the pivot only as a ray: dA along it trades
    against the angles (sweep 6: one grey camera, a still rig, RMSE 1-17 deg with the pivot in
    the state, 0.003-0.009 deg without). Then A stays at rig.suspension_point_m, with a warning
    that says how much the pivot's image moved."""
    pivot = session.marker("pivot")
    if pivot is None:
        return False
    seen = tracks[(tracks["marker"] == pivot.name) & (tracks["status"] == "ok") & tracks["camera"].isin(cameras)]
    n_cameras = seen["camera"].nunique()
    if n_cameras != 1:
        return n_cameras >= 2
    moved = float(np.sqrt(np.sum(np.var(seen[["u_px", "v_px"]].to_numpy(float), axis=0))))
    warn_once(log, ("pivot one camera", str(session.path), pivot.name),  # a still pivot loses nothing: INFO
              "reconstruct: only camera '%s' sees the pivot marker '%s', and one camera cannot tell its depth: A is "
              "held at rig.suspension_point_m (its image moved by %.2f px rms%s)", seen["camera"].iloc[0], pivot.name,
              moved, ": the platform moved, so give a platform log or a second camera on the pivot"
              if moved > PIVOT_MOVES_PX else "", level=logging.WARNING if moved > PIVOT_MOVES_PX else logging.INFO)
    return False


def build_timeline(rows: pd.DataFrame, all_times: np.ndarray, frame_interval_s: float) -> Timeline:
    """Union of measurement times and grid times k * frame_interval_s as filter events.

    rows: from :func:`measurement_rows`; all_times: every frame time t_s in tracks.csv.
    The grid spans them: k from the nearest to the first to the nearest to the last. With
    t_s = counter * interval (no timestamps, or timestamps jittering by less than half a
    frame) k runs from the first to the last frame counter, as the contract says; it also
    holds for a camera whose counters do not start where its clock does (counters from
    1000, timestamps from 0 s), where a grid of counters would lie off the record.
    One Group per (camera, frame); groups at the same time are applied one after another.
    """
    t_all = np.asarray(all_times, float)
    t_all = t_all[np.isfinite(t_all)]
    k = np.arange(nominal_k(t_all.min(), frame_interval_s), nominal_k(t_all.max(), frame_interval_s) + 1)
    grid_t = k * frame_interval_s
    t, cam, frame = (rows[c].to_numpy() for c in ("t_s", "cam", "frame"))
    new = np.ones(len(rows), bool)
    new[1:] = (cam[1:] != cam[:-1]) | (frame[1:] != frame[:-1]) | (t[1:] != t[:-1])
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(rows))
    times, inverse = np.unique(np.round(np.concatenate([t[starts], grid_t]), _TIME_DECIMALS), return_inverse=True)
    group_event, grid_event = inverse[: len(starts)], inverse[len(starts):]
    uv = rows[["u_px", "v_px"]].to_numpy(float)
    role = rows["role"].to_numpy()
    groups_at = [[] for _ in times]
    groups = []
    for i, (a, b, e) in enumerate(zip(starts, ends, group_event)):
        g = Group(i, int(e), int(cam[a]), int(frame[a]), role[a:b], uv[a:b].ravel())
        groups.append(g)
        groups_at[e].append(g)
    return Timeline(times, groups_at, groups, k, grid_t, grid_event)


def pixel_noise_guess(rows: pd.DataFrame, n_cameras: int, default_px: float = 0.5) -> np.ndarray:
    """Robust pixel-noise sigma (n_cameras,) from 4th differences of each marker's track.

    Over runs of consecutive frame counters, the 4th difference of white noise has
    sigma sqrt(70) sigma_px while a smooth swing (0.5-1.5 Hz at 30 fps) contributes a few
    hundredths of a pixel; the MAD ignores outliers. The filter then refines the scale.
    """
    sigma = np.full(n_cameras, default_px)
    for cam, sub in rows.groupby("cam"):
        d4 = []
        for _, m in sub.groupby("role"):
            f = m["frame"].to_numpy()
            uv = m[["u_px", "v_px"]].to_numpy(float)
            if len(f) > 4:
                consecutive = (f[4:] - f[:-4]) == 4  # counters increase, so no gap inside the window
                d4.append(np.diff(uv, n=4, axis=0)[consecutive].ravel())
        d4 = np.concatenate(d4) if d4 else np.zeros(0)
        if d4.size >= 20:
            sigma[cam] = max(1.4826 * np.median(np.abs(d4 - np.median(d4))) / np.sqrt(70.0), 0.02)
    return sigma


def usable_alignment(platform_log: PlatformLog | None, alignment: dict | None) -> tuple[float, float] | None:
    """(offset_s, drift_ppm) when both a log and a numeric alignment are given, else None."""
    if platform_log is None or not alignment or alignment.get("method") == "none":
        return None
    offset, drift = alignment.get("offset_s"), alignment.get("drift_ppm")
    if offset is None or not np.isfinite(offset):
        return None
    return float(offset), float(drift) if drift is not None and np.isfinite(drift) else 0.0


def clock_std(alignment: dict, t_camera: np.ndarray) -> np.ndarray:
    """The camera-to-platform clock's 1-sigma error (N,) s at camera times t_camera (N,).

    From alignment.json: offset_std_mid_s at t_mid_s and drift_std_ppm about it (the fit's two
    numbers are nearly uncorrelated there, docs/alignment.md); a file without those extension
    keys: offset_std_s at t = 0 and the drift std, the correlation left out. Manual: zero.
    """
    drift_std = float(alignment.get("drift_std_ppm") or 0.0) * 1e-6
    if "offset_std_mid_s" in alignment:
        std0, t0 = float(alignment["offset_std_mid_s"]), float(alignment["t_mid_s"])
    else:
        std0, t0 = float(alignment.get("offset_std_s") or 0.0), 0.0
    return np.hypot(std0, (np.asarray(t_camera, float) - t0) * drift_std)


def platform_pose(platform_log: PlatformLog, align: tuple[float, float], A_S: np.ndarray,
                  main_cable_m: float) -> "PlatformPose":
    """The log on the camera's clock (align: offset s, drift ppm); a gap whose fill would move A_S (3,)
    by more than FILL_TOLERANCE_DEG of the main cable is left out like the time beyond the log, with
    a warning."""
    pose = PlatformPose(platform_log, *align, A_S=A_S, fill_tolerance_m=main_cable_m * np.radians(FILL_TOLERANCE_DEG))
    for gap, error_m in pose.untrusted:
        warn_once(log, ("untrusted fill", platform_log.label(), gap.start),  # the fit judges it too: said once
                  "%s: the fill of the log's gap t_s %.3f to %.3f s is not to be trusted (tried on the "
                  "measured log beside it, it moves A by %.1f mm rms, %.2f deg of the main cable): its frames are "
                  "left empty", platform_log.label(), gap.start, gap.end, 1e3 * error_m,
                  np.degrees(error_m / main_cable_m))
    return pose


class PlatformPose:
    """The platform log as smooth functions of camera time (cubic splines of each channel).

    A_S (3,) and fill_tolerance_m: a gap of the log whose fill, tried on the measured log beside
    it (LogGap.fill_error), would move the ship-frame point A_S by more than fill_tolerance_m rms
    is untrusted: it is left out of :meth:`covers` like the time beyond the log.
    """

    def __init__(self, platform_log: PlatformLog, offset_s: float, drift_ppm: float,
                 A_S: np.ndarray | None = None, fill_tolerance_m: float = np.inf):
        self.log, self.offset_s, self.drift_ppm = platform_log, offset_s, drift_ppm
        channels = np.column_stack([platform_log.roll, platform_log.pitch, platform_log.yaw, platform_log.translation])
        self.spline = CubicSpline(platform_log.t_s, channels, axis=0)
        self.untrusted = [] if A_S is None else [
            (gap, error) for gap in platform_log.gaps
            if (error := self._fill_error_m(gap, A_S)) > fill_tolerance_m]

    def _fill_error_m(self, gap, A_S: np.ndarray) -> float:
        """Rms displacement (m) of A_S that the gap's fill error (6,) causes, channels independent."""
        middle = (0.5 * (gap.start + gap.end) - self.offset_s) / (1.0 + self.drift_ppm * 1e-6)
        lever = np.linalg.norm(self.suspension_sensitivity(A_S, np.array([middle]))[0], axis=1)  # (6,)
        moved = np.where(lever > 0, lever * np.asarray(gap.fill_error), 0.0)  # a channel A_S does not feel: 0 even if inf
        return float(np.sqrt(np.sum(moved**2)))

    def __call__(self, t_camera: np.ndarray) -> np.ndarray:
        """Camera times (N,) -> (N, 6) roll, pitch, yaw (rad), surge, sway, heave (m); outside the
        log its end values are held (see :meth:`covers`)."""
        tp = platform_time(t_camera, self.offset_s, self.drift_ppm)
        return self.spline(np.clip(tp, self.log.t_s[0], self.log.t_s[-1]))

    def untrusted_spans(self) -> list[tuple[float, float]]:
        """Camera-clock (start, end) of the untrusted gaps, with the spline's ringing beside them."""
        scale = 1.0 + self.drift_ppm * 1e-6
        ringing = SPLINE_RINGING_SAMPLES * self.log.median_interval_s()
        return [((gap.start - ringing - self.offset_s) / scale, (gap.end + ringing - self.offset_s) / scale)
                for gap, _ in self.untrusted]

    def covers(self, t_camera: np.ndarray) -> np.ndarray:
        """(N,) bool: the camera time maps inside the log and outside its untrusted gaps."""
        t = np.asarray(t_camera, float)
        tp = platform_time(t, self.offset_s, self.drift_ppm)
        inside = (tp >= self.log.t_s[0]) & (tp <= self.log.t_s[-1])
        for start, end in self.untrusted_spans():
            inside &= (t <= start) | (t >= end)
        return inside

    def suspension_rate(self, A_S: np.ndarray, t_camera: np.ndarray, h_s: float = 0.005) -> np.ndarray:
        """dA/dt (N, 3) m/s of the ship-frame point A_S at camera times (N,), by central differences."""
        t = np.asarray(t_camera, float)
        return (self.suspension_point(A_S, t + h_s) - self.suspension_point(A_S, t - h_s)) / (2 * h_s)

    def suspension_sensitivity(self, A_S: np.ndarray, t_camera: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """dA / d(log channel) (N, 6, 3) at camera times (N,): m per rad of roll, pitch, yaw, m per m of
        surge, sway, heave, by forward differences of the pose."""
        pose = self(np.asarray(t_camera, float))
        A = ship_to_world(A_S, pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3:6]).reshape(-1, 3)
        out = np.empty((len(pose), 6, 3))
        for k in range(6):
            moved = pose.copy()
            moved[:, k] += step
            out[:, k] = (ship_to_world(A_S, moved[:, 0], moved[:, 1], moved[:, 2], moved[:, 3:6]).reshape(-1, 3)
                         - A) / step
        return out

    def suspension_point(self, A_S: np.ndarray, t_camera: np.ndarray) -> np.ndarray:
        """A(t) (N, 3) in W for the ship-frame point A_S (3,)."""
        pose = self(t_camera)
        A = ship_to_world(A_S, pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3:6])
        return A.reshape(-1, 3)
