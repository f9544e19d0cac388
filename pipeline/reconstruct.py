"""Reconstruction: tracked marker pixels -> the four swing angles (angles.csv, aligned.csv).

An unscented Kalman filter over the angles and their rates (plus the suspension point's
offset when a pivot marker moves and no platform log says how), measured through the full
calibrated projection of every camera, one camera frame at a time at its own time stamp;
then an RTS smoother. docs/reconstruction.md has the model, the choices and the checks.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration
from pipeline.codec_lag import PictureLag, has_picture_types, lags_to_take_out, on_intra_timing
from pipeline.errors import StageError
from pipeline.log_once import warn_once
from pipeline.model.geometry import rig_points
from pipeline.platform_log import PlatformLog
from pipeline.reconstruct_inputs import (Timeline, build_timeline, clock_std, measurement_rows, pivot_is_observable,
                                         pixel_noise_guess, platform_pose, unbridged_angles, usable_alignment)
from pipeline.reconstruct_bias import (SLOW_ERROR_PRIOR_PX, predicted_pixels, slow_error_sigmas, slow_error_std,
                                      slow_residuals, stacked)
from pipeline.reconstruct_grazing import warn_if_grazing
from pipeline.reconstruct_std import (board_corners, camera_gains, joint_parameter_cov, pixel_covariances,
                                      unstated_uncertainty)
from pipeline.reconstruct_std import calibration_std as calibration_std_of
from pipeline.reconstruct_std import log_noise_std, smoother_averaging, timing_std
from pipeline.session import ANGLES, Session
from pipeline.ukf_filter import FilterSetup, run_filter, smooth, tune_noise
from pipeline.ukf_model import ROLES, MarkerProjector, StateLayout, initial_angles, on_upper_branch

log = logging.getLogger(__name__)

ANGLE_COLUMNS = [f"{a}_deg" for a in ANGLES]
STD_COLUMNS = [f"{a}_std_deg" for a in ANGLES]  # total: the smoother's std and the five shares below, in quadrature
FILTER_STD_COLUMNS = [f"{a}_std_filter_deg" for a in ANGLES]  # extension: the smoother's own std
CALIB_STD_COLUMNS = [f"{a}_std_calib_deg" for a in ANGLES]  # extension: the calibration's share
TIMING_STD_COLUMNS = [f"{a}_std_timing_deg" for a in ANGLES]  # extension: the clock alignment's share
SLOW_STD_COLUMNS = [f"{a}_std_slow_deg" for a in ANGLES]  # extension: the tracker's slow errors' share
LOG_STD_COLUMNS = [f"{a}_std_log_deg" for a in ANGLES]  # extension: the platform log's noise share
CODEC_STD_COLUMNS = [f"{a}_std_codec_deg" for a in ANGLES]  # extension: inter-frame video's correlated errors
PART_STD_COLUMNS = (CALIB_STD_COLUMNS, TIMING_STD_COLUMNS, SLOW_STD_COLUMNS, LOG_STD_COLUMNS,
                    CODEC_STD_COLUMNS)  # _systematic_std's order
CONTRACT_COLUMNS = ["t_s", *ANGLE_COLUMNS, *STD_COLUMNS, "status"]
COLUMNS = [*CONTRACT_COLUMNS, *FILTER_STD_COLUMNS, *(c for part in PART_STD_COLUMNS for c in part)]

Q_PIVOT = 0.05  # m^2/s^3, white acceleration of A: sea-state 6 roll moves a 2.2 m boom tip by ~0.3 m²/s² rms
TUNE_EVENTS = 200  # events used to tune the noise (about 3 s of two cameras)
BURN_IN_EVENTS = 30  # events after the start left out of the likelihood (initial transient)
# An inter-frame codec's pixel errors stay correlated over a few pictures, which the smoother's white-noise
# std counts as fresh: on paired PNG / mp4v renders its angle error was this many times that std (rms of
# 24 seed-angles, 0.81-1.79: benchmarks/diag_codec_error.py, docs/reconstruction.md)
CODEC_ERROR_OVER_FILTER_STD = 1.24
POORLY_SEEN_DEG = 0.25  # an angle whose rms std exceeds this is named in a warning (_warn_poorly_seen)
P0_ANGLE_STD = np.radians([2.0, 60.0, 600.0])  # prior std of the angles (rad), rates, accelerations
P0_PIVOT_STD = (0.3, 0.2, 1.0)  # and of dA (m; the platform can move A by tens of cm), its rate (m/s), acceleration (m/s^2)
COVER_BRANCH_RAD = 3 * P0_ANGLE_STD[0]  # one camera: the start's prior covers a mirror branch nearer than this


@dataclass
class Reconstruction:
    """Results on the grid of N nominal frame times.

    angles / aligned: the contract's DataFrames; t_s (N,); state (N, n) smoothed state
    (layout in ``layout``), state_std (N, n); A, M, K (N, 3) suspension point, hook and
    payload centres in W (K NaN without a payload); info: tuned noise and counts.
    """

    angles: pd.DataFrame
    aligned: pd.DataFrame
    t_s: np.ndarray
    state: np.ndarray
    state_std: np.ndarray
    layout: StateLayout
    A: np.ndarray
    M: np.ndarray
    K: np.ndarray
    info: dict = field(default_factory=dict)


def reconstruct(session: Session, tracks: pd.DataFrame, calibrations: dict[str, CameraCalibration],
                platform_log: PlatformLog | None = None, alignment: dict | None = None,
                sphere_correction: bool = True, calibration_std: bool = True) -> Reconstruction:
    """Tracks (tracks.csv columns) -> smoothed angles with 1-sigma std on the nominal frame grid.

    A(t): from the platform log at t_platform = offset_s + (1 + drift_ppm 1e-6) t when a
    log and a numeric alignment are given; else fixed at rig.suspension_point_m, with a
    filtered offset when a pivot marker is tracked. calibration_std: add the calibration's
    share (pipeline/reconstruct_std.py) to the reported std.
    """
    rig = session.rig
    cameras = list(calibrations)
    align = usable_alignment(platform_log, alignment)
    A_S = np.asarray(rig.suspension_point_m, float)
    pose = platform_pose(platform_log.as_camera_sees_it(session.frame_interval_s), align, A_S, rig.main_cable_m) if align else None
    has_pivot = pose is None and pivot_is_observable(session, tracks, cameras)
    rows = measurement_rows(session, tracks, cameras, use_pivot=has_pivot)
    if pose:  # beyond the log A(t) is unknown: such pixels would pull the smoother's last covered rows
        rows = rows[pose.covers(rows["t_s"].to_numpy(float))].reset_index(drop=True)
    if not (rows["role"] == 0).any():
        raise StageError("tracks.csv: no usable hook measurement (status ok) in any calibrated camera")
    has_payload = rig.is_double and (rows["role"] == 1).any()
    has_pivot = has_pivot and bool((rows["role"] == 2).any())
    layout = StateLayout(4 if has_payload else 2, has_pivot)
    timeline = build_timeline(rows, tracks["t_s"].to_numpy(float), session.frame_interval_s)
    A_nom = pose.suspension_point(A_S, timeline.times) if pose else np.tile(A_S, (len(timeline.times), 1))

    radii = np.zeros(len(ROLES))
    for m in session.markers:
        if m.role in ROLES:
            radii[ROLES.index(m.role)] = m.radius_m
    h = MarkerProjector([calibrations[c] for c in cameras], layout, rig.main_cable_m,
                        rig.link_cable_m if has_payload else None, radii, sphere_correction)
    def start_from(g):
        starts = _branch_starts(g, calibrations[cameras[g.cam]], A_nom[g.event], layout, rig, len(cameras) > 1)
        others = _simultaneous_groups(timeline, g, 0.5 * session.frame_interval_s)
        if len(starts) == 1 or not others:
            return starts[0]  # one camera: the lower intersections (see _branch_check)
        # the other cameras' pixels of the same moment tell a marker from its mirror image
        return min(starts, key=lambda start: _misfit(h, start[0], others, A_nom))

    first = next(g for g in timeline.groups if 0 in g.roles)
    x0, P0 = start_from(first)
    setup = FilterSetup(timeline.times, timeline.groups_at, A_nom, h, layout, x0, P0,
                        pixel_noise_guess(rows, len(cameras)), reinit=start_from,
                        wrong_branch=_branch_check(h, calibrations[cameras[0]], A_nom) if len(cameras) == 1 else None,
                        start_event=first.event)
    n_tune = min(TUNE_EVENTS, len(timeline.times) - first.event)
    # a record shorter than the burn-in keeps two thirds of its events in the likelihood; both count
    # from the filter's start
    q_angle, c = tune_noise(setup, Q_PIVOT, first.event + n_tune, first.event + min(BURN_IN_EVENTS, n_tune // 3))
    setup.sigma_px = setup.sigma_px * np.sqrt(c)
    inter_frame = has_picture_types(rows)
    if inter_frame:  # inter-frame video: put the predicted pictures on the intra ones' timing
        timeline, lags, run, (xs, Ps) = _on_intra_timing(setup, timeline, rows, (q_angle * c, Q_PIVOT * c),
                                                         tracks["t_s"].to_numpy(float), session, cameras)
    else:
        lags, run = [], run_filter(setup, q_angle * c, Q_PIVOT * c)
        xs, Ps = smooth(run)
    info = {"q_angle_rad2_s3": q_angle * c, "sigma_px": dict(zip(cameras, setup.sigma_px.tolist())),
            "n_used": run.n_used, "n_gated": run.n_gated, "n_reinit": run.n_reinit, "layout": layout,
            "picture_lags": lags}
    log.info("reconstruct: %d marker measurements used, %d gated as outliers, %d restarts; sigma_px %s",
             run.n_used, run.n_gated, run.n_reinit, ", ".join(f"{k} {v:.3f}" for k, v in info["sigma_px"].items()))
    e = timeline.grid_event
    covs = None
    if calibration_std:
        boards = {c: board_corners(session, c) for c in cameras}
        covs = joint_parameter_cov({c: calibrations[c] for c in cameras}, boards)
        _warn_unstated(calibrations, boards)
    cam_roles = [np.unique(rows.loc[rows["cam"] == c, "role"].to_numpy()) for c in range(len(cameras))]
    # hook, payload, and the pivot where its offset is a state (its pixels then take up the calibration
    # and slow errors that move dA rather than the angles: reconstruct_std.camera_gains)
    cam_roles = [r if layout.pivot else r[r < 2] for r in cam_roles]
    tracks_order = [(c, int(r)) for c, roles in enumerate(cam_roles) for r in roles]  # as the gains stack them
    slow = slow_residuals(h, xs, A_nom, timeline, tracks_order, session.frame_interval_s)
    state_std = np.sqrt(np.einsum("nii->ni", Ps[e]))  # (N, n) the smoother's std on the grid
    log_noise = None
    if pose:  # the log's noise (6,) and the frames over which it stays correlated
        noise, correlated_s = platform_log.noise_as_camera_sees_it(session.frame_interval_s)
        log_noise = (noise, correlated_s / session.frame_interval_s)
    std_parts, info["slow_error_px"] = _systematic_std(h, xs[e], A_nom[e], cam_roles, setup.sigma_px, covs, pose,
                                                       A_S, timeline.grid_t, alignment, slow, log_noise,
                                                       inter_frame, state_std[:, layout.angles])
    rec = _results(timeline, xs, state_std, std_parts, A_nom, layout, session, has_payload, pose, info)
    info["lone_grazing_share"] = warn_if_grazing(rows, calibrations, rec.t_s, rec.A, rec.M, session.frame_interval_s)
    return rec


def _systematic_std(h: MarkerProjector, x, A, cam_roles: list[np.ndarray], sigma_px, covs, pose, A_S, t, alignment,
                    slow: tuple[np.ndarray, np.ndarray], log_noise, inter_frame: bool,
                    filter_std: np.ndarray) -> tuple[tuple[np.ndarray, ...], float]:
    """The calibration's, the clock alignment's, the tracker's slow errors', the platform log's noise and
    the codec's shares of the std (PART_STD_COLUMNS' order), each (N, n_angles) rad (calibration zero when
    not asked for (covs None), clock and log zero without a platform log, codec zero without inter_frame),
    from one set of per-camera gains; and the slow errors' sigma_b (px, reconstruct_bias) the share was made
    with. inter_frame (video predicting pictures from earlier ones): the slow errors are at least SLOW_ERROR_PRIOR_PX,
    and std_codec = sqrt(CODEC_ERROR_OVER_FILTER_STD^2 - 1) filter_std (N, n_angles), the smoother's own std."""
    gains = camera_gains(h, x, A, cam_roles, sigma_px)
    C = pixel_covariances(h, x, A, cam_roles, covs) if covs is not None else None
    H, G = stacked(gains)
    groups = np.concatenate([np.repeat(roles == 2, 2) for roles in cam_roles if len(roles)]).astype(int)  # pivot: 1
    measured = slow_error_sigmas(*slow, H, G, C, groups)
    sigma_b = np.full(groups.max() + 1, SLOW_ERROR_PRIOR_PX) if measured is None else measured
    exact = C is None or not C.any()  # else the disagreement holds the calibrations' errors too (reconstruct_bias)
    added = sigma_b if exact else np.minimum(sigma_b, SLOW_ERROR_PRIOR_PX)
    # an mp4v session's error exceeds the same setup's in PNG frames by 0.02 / 0.02 / 0.04 / 0.05 deg on
    # every seed, correlated over the groups of pictures, which the disagreement leaves to the calibration
    added = np.maximum(added, SLOW_ERROR_PRIOR_PX) if inter_frame else added
    n_angles = h.layout.n_angles
    std_slow = slow_error_std(G, added[groups])[:, :n_angles]
    std_calib = calibration_std_of(G, C, n_angles) if C is not None else np.zeros_like(std_slow)
    std_timing, std_log = np.zeros_like(std_slow), np.zeros_like(std_slow)
    if pose:
        std_timing = timing_std(h, x, A, pose.suspension_rate(A_S, t), cam_roles, gains, clock_std(alignment, t))
        noise, frames = log_noise
        std_log = log_noise_std(h, x, A, pose.suspension_sensitivity(A_S, t), cam_roles, gains, noise,
                                smoother_averaging(gains, sigma_px, filter_std, frames))
    std_codec = filter_std * (np.sqrt(CODEC_ERROR_OVER_FILTER_STD**2 - 1.0) if inter_frame else 0.0)
    rms = {name: np.round(np.degrees(np.sqrt(np.mean(s**2, 0))), 4)
           for name, s in (("calibration", std_calib), ("clock alignment", std_timing), ("slow tracking", std_slow),
                           ("log noise", std_log), ("codec", std_codec))}
    pivot = f", the pivot's {sigma_b[1]:.3f} px" if len(sigma_b) > 1 else ""
    log.info("reconstruct: std (rms, deg) of the %s; slow tracking errors %.3f px%s (%s; %s)",
             "; ".join(f"{k} {v}" for k, v in rms.items()), sigma_b[0], pivot,
             "assumed: one camera cannot disagree" if measured is None else "the cameras' disagreement",
             "added: exact calibrations" if exact else f"{added[0]:.3f} px added: the rest is the calibrations' own")
    return (std_calib, std_timing, std_slow, std_log, std_codec), float(added[0])


LAG_PASSES = 3  # filter passes at most to measure and take out the picture lags


def _on_intra_timing(setup: FilterSetup, timeline: Timeline, rows: pd.DataFrame, q: tuple[float, float],
                     all_times: np.ndarray, session: Session, cameras: list[str]):
    """The timeline with every predicted picture's pixels on the intra pictures' timing
    (pipeline/codec_lag.py), set into ``setup``; the lags taken out (none: unchanged); and
    the filter pass on that timeline with its smoothed (xs, Ps).

    Each pass reads the lags off the residuals of a filter and smoother pass and takes them out;
    the next pass measures what is left. One pass recovers only part of a lag: the state
    follows the predicted pictures (11 frames in 12) and is pulled towards the intra ones where
    they fall, which all cameras have on the same frames (a 5 ms payload lag common to both
    cameras: 2.8 ms found in the first pass). Stops when no lag is left beyond its noise.
    q: (q_angle, q_pivot); rows: the measurement rows of the timeline.
    """
    total: dict[tuple, PictureLag] = {}
    for done in range(LAG_PASSES + 1):
        run = run_filter(setup, *q)
        xs, Ps = smooth(run)
        if done == LAG_PASSES:
            break
        lags, velocity = lags_to_take_out(rows, predicted_pixels(setup.h, xs, setup.A_nom, timeline.groups))
        if not lags:
            break
        rows = on_intra_timing(rows, velocity, lags)
        timeline = build_timeline(rows, all_times, session.frame_interval_s)
        setup.groups_at = timeline.groups_at
        for lag in lags:
            key = (lag.camera, lag.role, lag.picture)
            before = total[key].lead_s if key in total else 0.0
            total[key] = PictureLag(*key, before + lag.applied_s, lag.std_s, lag.n)
    for lag in total.values():
        log.info("reconstruct: camera '%s' %s, %s pictures led the intra ones by %+.2f / %+.2f ms (u / v, last "
                 "pass's std %.2f / %.2f ms, %d frames): taken out", cameras[lag.camera], ROLES[lag.role],
                 lag.picture, *(1e3 * lag.lead_s), *(1e3 * lag.std_s), lag.n)
    return timeline, list(total.values()), run, (xs, Ps)


BRANCH_SEPARATION_M = 0.05  # closer branches are within the filter's reach: no check


def _branch_check(h: MarkerProjector, cal: CameraCalibration, A_nom: np.ndarray):
    """(Group, x) -> True when x puts the hook on the upper intersection of its pixel's ray (one camera).

    A_nom (E, 3): nominal suspension point per event."""
    def wrong(g, x):
        if 0 not in g.roles:
            return False
        M, _, A = h.points(x[None], A_nom[g.event])[0]
        uv = g.z.reshape(-1, 2)[list(g.roles).index(0)]
        return on_upper_branch(cal, uv, A, h.L1, M, BRANCH_SEPARATION_M)
    return wrong


def _branch_starts(g, cal: CameraCalibration, A: np.ndarray, layout: StateLayout, rig,
                   other_cameras: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Starts (x0 (n,), P0 (n, n)) from one camera frame g that saw the hook, by ray casting
    (rates 0): the lower ray-sphere intersections first, then each plausible upper one (hook,
    payload); other_cameras: more cameras will see the markers too."""
    uv = g.z.reshape(-1, 2)
    roles = list(g.roles)
    args = (cal, uv[roles.index(0)], uv[roles.index(1)] if 1 in roles else None, A, rig.main_cable_m,
            rig.link_cable_m)
    starts = []
    for hook_upper in (False, True):
        q, spread = initial_angles(*args, upper=(hook_upper, False))
        if hook_upper and not spread[:2].any():
            break  # the hook's other intersection is no plausible swing
        starts.append(_initial_state(q, spread, layout, other_cameras))
        if spread[2:layout.n_angles].any():  # the payload's other intersection about this hook position
            starts.append(_initial_state(initial_angles(*args, upper=(hook_upper, True))[0], spread, layout,
                                         other_cameras))
    return starts


def _simultaneous_groups(timeline: Timeline, g, max_dt: float) -> list:
    """The other cameras' groups within max_dt (s) of group g's time (the same moment)."""
    t = timeline.times[g.event]
    lo = int(np.searchsorted(timeline.times, t - max_dt, side="left"))
    hi = int(np.searchsorted(timeline.times, t + max_dt, side="right"))
    return [o for e in range(lo, hi) for o in timeline.groups_at[e] if o.cam != g.cam]


def _misfit(h: MarkerProjector, x: np.ndarray, groups: list, A_nom: np.ndarray) -> float:
    """Sum of squared pixel residuals (px^2) of state x (n,) against the groups' measurements."""
    return sum(float(np.sum((h(x[None], A_nom[o.event], o.cam, o.roles)[0] - o.z) ** 2)) for o in groups)


def _initial_state(q: np.ndarray, spread: np.ndarray, layout: StateLayout,
                   other_cameras: bool) -> tuple[np.ndarray, np.ndarray]:
    """x0 (n,), P0 (n, n) at angles q (4,) rad, rates 0, with the ray-sphere branches' spread (4,) rad."""
    x0 = np.zeros(layout.n)
    x0[layout.angles] = q[: layout.n_angles]
    std = np.zeros(layout.n)
    for d in range(layout.order):  # prior std of each derivative: a pendulum of unknown phase
        std[layout.block(d)][layout.angles] = P0_ANGLE_STD[d]
        std[layout.block(d)][layout.offset] = P0_PIVOT_STD[d]
    # one camera leaves a marker's depth ambiguous between two ray-sphere intersections: the prior covers
    # the other one. With more cameras always (their pixels settle what is left within a frame or two);
    # alone only when it is near: a far one is a separate solution, and a prior straddling both put the
    # unscented mean between them (one camera, branches 17 deg apart: 1 s of 4-deg errors and restarts)
    spread = spread[: layout.n_angles]
    covered = spread if other_cameras else np.where(spread < COVER_BRANCH_RAD, spread, 0.0)
    std[layout.angles] = np.hypot(std[layout.angles], 0.5 * covered)
    return x0, np.diag(std**2)


def _warn_unstated(calibrations: dict[str, CameraCalibration], boards: dict[str, np.ndarray | None]) -> None:
    """One warning per calibration whose uncertainty is partly unknown (so left out of the std)."""
    for camera, cal in calibrations.items():
        unknown = unstated_uncertainty(cal, boards.get(camera))
        if unknown:  # keyed by the calibration itself: the error budget's twins reconstruct with it again
            # (rms_px as text: an unknown RMS is NaN, which equals nothing, so it had warned every time)
            key = ("unstated", camera, str(cal.rms_px), *np.round(np.r_[cal.rvec, cal.tvec], 9), *unknown)
            warn_once(log, key, "camera '%s': its calibration states no uncertainty of its %s: the angles' std "
                      "leaves that error out", camera, " nor of its ".join(unknown))


def _results(timeline: Timeline, xs, std, std_parts, A_nom, layout: StateLayout, session, has_payload, pose,
             info):
    """Grid-row DataFrames and world-frame arrays from the smoothed states xs (E, n) and their std on the
    grid (N, n); std_parts: the std shares of
    _systematic_std (PART_STD_COLUMNS' order), each (N, n_angles) rad, independent of the filter's and
    each other.

    Grid rows the platform log does not reach are left empty (NaN angles and std, status
    bridged): there A(t) is the log's end pose held, and the angles measured from it are
    off by as much as the platform moved (a log 93 % of the video long: 2-7 deg).
    """
    rig = session.rig
    e = timeline.grid_event
    x = xs[e]
    q, q_std, q_filter = (np.full((len(e), 4), np.nan) for _ in range(3))
    q_parts = [np.full((len(e), 4), np.nan) for _ in std_parts]  # in PART_STD_COLUMNS' order
    q[:, : layout.n_angles] = x[:, layout.angles]
    q_filter[:, : layout.n_angles] = std[:, layout.angles]
    for q_part, part in zip(q_parts, std_parts):
        q_part[:, : layout.n_angles] = part
    q_std[:, : layout.n_angles] = np.sqrt(std[:, layout.angles] ** 2 + sum(part**2 for part in std_parts))
    off_log = ~pose.covers(timeline.grid_t) if pose else np.zeros(len(e), bool)
    if off_log.any():
        first, last = timeline.grid_t[off_log].min(), timeline.grid_t[off_log].max()
        warn_once(log, ("off log", str(session.path), int(off_log.sum()), round(first, 3), round(last, 3)),
                  "reconstruct: %d frame times (%.3f to %.3f s) lie outside the platform log or in a gap of it not to "
                  "be trusted: their angles are left empty (NaN, status bridged)", int(off_log.sum()), first, last)
        for arr in (q, q_std, q_filter, *q_parts):
            arr[off_log] = np.nan
    for rows, cols in unbridged_angles(timeline, session, layout.n_angles):
        for arr in (q, q_std, q_filter, *q_parts):
            arr[np.ix_(rows, cols)] = np.nan
    A = A_nom[e] + (x[:, layout.offset] if layout.pivot else 0.0)
    M, K = rig_points(A, np.nan_to_num(q), rig.main_cable_m, rig.link_cable_m if has_payload else None)
    angles = pd.DataFrame(np.column_stack([timeline.grid_t, np.degrees(q), np.degrees(q_std)]),
                          columns=CONTRACT_COLUMNS[:-1])
    angles["status"] = np.where(timeline.seen_rows(session.frame_interval_s) & ~off_log, "measured", "bridged")
    angles[FILTER_STD_COLUMNS] = np.degrees(q_filter)
    for columns, q_part in zip(PART_STD_COLUMNS, q_parts):
        angles[columns] = np.degrees(q_part)
    aligned = angles.copy()
    roll_pitch = np.degrees(pose(timeline.grid_t)[:, :2]) if pose else np.zeros((len(e), 2))
    roll_pitch[off_log] = np.nan
    aligned["roll_deg"], aligned["pitch_deg"] = roll_pitch[:, 0], roll_pitch[:, 1]
    n_bridged = int((angles["status"] == "bridged").sum())
    log.info("reconstruct: %d frame times, %d bridged", len(angles), n_bridged)
    _warn_poorly_seen(angles, len(session.cameras))
    info["n_bridged"] = n_bridged
    return Reconstruction(angles, aligned, timeline.grid_t, x, std, layout, A, M, K, info)


def _warn_poorly_seen(angles: pd.DataFrame, n_cameras: int) -> None:
    """A warning naming the angles whose rms std exceeds POORLY_SEEN_DEG: the cameras' geometry
    leaves them barely observed (sweep 4: one camera looking along the out-of-plane swing, 60 fps
    at 960 x 720, psi1 / psi2 rms std 0.55 / 2.2 deg, errors 0.88 / 2.1 deg, most of them in the
    half second where the hook crossed the line of sight; the samples: 0.03-0.07 deg)."""
    rms = np.sqrt((angles[STD_COLUMNS] ** 2).mean())
    poor = [f"{a} {rms[f'{a}_std_deg']:.2f}" for a in ANGLES if rms[f"{a}_std_deg"] > POORLY_SEEN_DEG]
    if poor:
        hint = "its line of sight runs along the swing" if n_cameras == 1 else "the cameras see it from similar directions"
        warn_once(log, ("poorly seen", *(p.split()[0] for p in poor)), "reconstruct: the cameras barely see %s (rms std, deg; %s): add a "
                  "camera looking across that swing, or view the rig from higher up", ", ".join(poor), hint)
