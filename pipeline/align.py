"""Camera clock -> platform clock, estimated from the video itself (alignment.json).

``t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera``. Markers fixed on the platform
(role pivot at A = rig.suspension_point_m, role platform at their position_m) move with
the logged pose; projected through each camera's calibration they predict pixel
trajectories that the tracked ones must match. A masked normalised cross-correlation over
the offset search window (sub-sample by a parabola through its peak) gives the coarse
offset; robust least squares on the pixel residuals then refines offset, drift and, per (camera, marker) track, a constant pixel bias and a
linear gain on the predicted motion (they absorb small calibration and sphere-centroid
errors, which carry no timing information). See docs/alignment.md.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from calibration.io import CameraCalibration
from pipeline.align_coarse import MIN_COVER, Coarse, coarse_offset
from pipeline.codec_lag import (has_picture_types, lags_to_take_out, mixes_intra_and_predicted, on_intra_timing,
                                picture_types)
from pipeline.errors import StageError
from pipeline.model.geometry import ship_to_world
from pipeline.platform_log import PlatformLog, check_coverage, platform_time

log = logging.getLogger(__name__)

MIN_SAMPLES = 20  # status-ok samples a track needs to take part
MIN_R2 = 0.5  # share of the tracked pixel motion the logged motion must explain
FAR_CLOCK_STD_RATIO = 10.0  # offset_s this much less certain than at mid-record: a clock counting from far away
#   (Unix time), whose offset_s, at camera time 0, is not the number to quote
CLUSTER_S = 0.2  # s, residuals this close in time share log noise: one cluster of the covariance
HAC_S = 1.0  # s, the clusters' scores correlate over this (the tracker's slow errors: reconstruct_bias.WINDOW_S)
GAP_MARGIN_S = 0.05  # s, samples this close to a gap of the log are left out too (the coarse clock's error)
# s, the offset's std floor with inter-frame video: the intra pictures' own lag, which no picture in the
# video shows (the predicted pictures' lag relative to them is taken out: _on_intra_timing)
INTRA_LAG_STD_S = 1.0e-3
DERIV_H = 0.01  # s, central-difference step of d(pixel)/d(platform time), over a few log samples


@dataclass
class AlignmentResult:
    """The contract's alignment.json; numbers are None for method "none"."""

    method: str  # auto | manual | none
    offset_s: float | None = None
    offset_std_s: float | None = None
    drift_ppm: float | None = None
    drift_std_ppm: float | None = None
    quality: float | None = None
    extra: dict = field(default_factory=dict)  # documented extension keys (docs/alignment.md)

    def to_json(self) -> dict:
        data = {"offset_s": self.offset_s, "offset_std_s": self.offset_std_s, "drift_ppm": self.drift_ppm,
                "drift_std_ppm": self.drift_std_ppm, "method": self.method, "quality": self.quality}
        data.update(self.extra)
        return data


@dataclass(frozen=True)
class _Track:
    """Status-ok samples of one platform-fixed marker in one camera.

    p_S (3,) ship-frame position; t (n,) camera clock (s); uv (n, 2) tracked pixels; picture
    (n,) the video's picture types ("" for PNG frames).
    """

    camera: str
    marker: str
    p_S: np.ndarray
    cal: CameraCalibration
    t: np.ndarray
    uv: np.ndarray
    picture: np.ndarray

    def predict(self, platform_log: PlatformLog, t_platform) -> np.ndarray:
        """Pixels (n, 2) where the log puts this marker at platform times (n,)."""
        roll, pitch, yaw, translation = platform_log.pose_at(t_platform)
        return self.cal.project(ship_to_world(self.p_S, roll, pitch, yaw, translation))


def estimate_alignment(session, tracks: pd.DataFrame, calibrations: dict[str, CameraCalibration],
                       platform_log: PlatformLog | None) -> AlignmentResult:
    """Alignment of the contract: "none" without a log, "manual" from session.toml, else "auto"."""
    if platform_log is None:
        return AlignmentResult("none", extra={"covers": None})
    cfg = session.alignment
    span = (float(tracks["t_s"].min()), float(tracks["t_s"].max())) if len(tracks) else None
    if cfg.method == "manual":
        extra = {}
        if span is not None:
            covered = check_coverage(platform_log, *span, cfg.offset_s, cfg.drift_ppm, MIN_COVER)
            extra = {"covers": covered == span, "covered_s": list(covered)}
        return AlignmentResult("manual", cfg.offset_s, 0.0, cfg.drift_ppm, 0.0, None, extra)
    platform_tracks = _platform_tracks(session, tracks, calibrations)
    platform_log = platform_log.as_camera_sees_it(session.frame_interval_s)
    coarse = coarse_offset(platform_tracks, platform_log, cfg.offset_s, cfg.search_s, cfg.drift_ppm)
    # checked at the coarse offset: the refinement moves it by a few ms at most
    covered = check_coverage(platform_log, *span, coarse.offset_s, cfg.drift_ppm, MIN_COVER)
    platform_tracks = _measured_samples(_clip_tracks(platform_tracks, covered), platform_log, coarse.offset_s,
                                        cfg.drift_ppm)
    result, predicted = _refine(platform_tracks, platform_log, coarse, cfg.drift_ppm)
    on_intra = _on_intra_timing(platform_tracks, predicted)  # inter-frame video: pivot lag of predicted pictures
    if on_intra is not None:
        result, _ = _refine(on_intra, platform_log, coarse, cfg.drift_ppm)
    if any(mixes_intra_and_predicted(tr.picture) for tr in platform_tracks):
        result = _with_intra_lag(result)
    t_mid = result.extra["t_mid_s"]
    result.extra.update(covers=covered == span, covered_s=list(covered),
                        clock_difference_mid_s=result.offset_s + result.drift_ppm * 1e-6 * t_mid)
    log.info("alignment: offset %.4f +- %.4f s, drift %.1f +- %.1f ppm, quality %.2f", result.offset_s,
             result.offset_std_s, result.drift_ppm, result.drift_std_ppm, result.quality)
    if result.offset_std_s > FAR_CLOCK_STD_RATIO * result.extra["offset_std_mid_s"]:
        log.info("alignment: offset_s refers to camera time 0, %.4g s from the record, where the drift's std makes "
                 "it %.3g s uncertain; at the record's middle (t_mid_s %.6f) t_platform - t_camera = %.6f +- %.6f s "
                 "(alignment.json clock_difference_mid_s, offset_std_mid_s)", t_mid, result.offset_std_s, t_mid,
                 result.extra["clock_difference_mid_s"], result.extra["offset_std_mid_s"])
    return result


def _with_intra_lag(result: AlignmentResult) -> AlignmentResult:
    """The result with INTRA_LAG_STD_S added in quadrature to the offset's std (both forms), and
    recorded as extra["offset_std_codec_s"]: the intra pictures' own lag is not seen in the video.

    Measured: a platform moving at 1.0 / 1.3 s periods (two 10 s mp4v seeds) aligned 0.91 / 0.81 ms
    early with a std of 0.09-0.10 ms at mid-record (z -9); the same seeds in PNG frames -0.01 / +0.04
    ms (std 0.05); the sea5 sample's mp4v +0.05 (std 0.34). docs/alignment.md.
    """
    extra = dict(result.extra, offset_std_codec_s=INTRA_LAG_STD_S,
                 offset_std_mid_s=float(np.hypot(result.extra["offset_std_mid_s"], INTRA_LAG_STD_S)))
    return dataclasses.replace(result, offset_std_s=float(np.hypot(result.offset_std_s, INTRA_LAG_STD_S)),
                               extra=extra)


def _platform_tracks(session, tracks: pd.DataFrame, calibrations) -> list[_Track]:
    """One _Track per (calibrated camera, pivot/platform marker) with enough ok samples."""
    positions = {m.name: np.asarray(session.rig.suspension_point_m if m.role == "pivot" else m.position_m, float)
                 for m in session.markers if m.role in ("pivot", "platform")}
    ok = tracks[(tracks["status"] == "ok") & tracks["marker"].isin(list(positions))
                & tracks["camera"].isin(list(calibrations))]
    ok = ok[np.isfinite(ok["u_px"].to_numpy(float)) & np.isfinite(ok["v_px"].to_numpy(float))]
    out = []
    for (camera, marker), group in ok.groupby(["camera", "marker"], sort=True):
        if len(group) >= MIN_SAMPLES:
            group = group.sort_values("t_s")
            pictures = picture_types(group) if "picture" in group.columns else np.full(len(group), "")
            out.append(_Track(str(camera), str(marker), positions[marker], calibrations[camera],
                              group["t_s"].to_numpy(float), group[["u_px", "v_px"]].to_numpy(float), pictures))
    if not out:
        raise StageError(f"{session.toml_path}: no pivot or platform marker tracked (status ok, >= {MIN_SAMPLES} "
                         "frames) in a calibrated camera, so the clocks cannot be aligned from the video; "
                         "set [alignment] method = \"manual\"")
    return out


def _clip_tracks(tracks: list[_Track], covered: tuple[float, float]) -> list[_Track]:
    """The tracks restricted to the camera-clock interval the log covers."""
    return _kept(tracks, [(tr.t >= covered[0]) & (tr.t <= covered[1]) for tr in tracks])


def _measured_samples(tracks: list[_Track], platform_log: PlatformLog, offset_s: float,
                      drift_ppm: float) -> list[_Track]:
    """The tracks without the samples whose platform time (at the coarse clock, widened by
    GAP_MARGIN_S) falls in a filled gap of the log: there the log was not measured."""
    if not platform_log.gaps:
        return tracks
    tps = [platform_time(tr.t, offset_s, drift_ppm) for tr in tracks]
    return _kept(tracks, [platform_log.measured(tp - GAP_MARGIN_S) & platform_log.measured(tp + GAP_MARGIN_S)
                          for tp in tps])


def _kept(tracks: list[_Track], keeps: list[np.ndarray]) -> list[_Track]:
    """Each track's samples where its mask (n_k,) is True; tracks left with fewer than MIN_SAMPLES dropped."""
    out = [dataclasses.replace(tr, t=tr.t[k], uv=tr.uv[k], picture=tr.picture[k]) for tr, k in zip(tracks, keeps)]
    return [tr for tr in out if tr.t.size >= MIN_SAMPLES]


class _PixelModel:
    """Stacked residuals of all tracks for x = (a, drift_ppm, then per track b_u, b_v, e_uu, e_uv, e_vu, e_vv).

    a is the platform time at the camera time t_mid (centred so that a and the drift are
    nearly uncorrelated). Per track, the prediction p is corrected by a bias b and a linear
    gain E on its displacement from the track's mean pixel c: p + b + E (p - c). A calibration
    error maps the marker's small motion to a slightly scaled, rotated or sheared one, a
    first-order affine error that carries no timing information but, left in the residuals,
    leaks into the drift (sea5 sample: -47 ppm with the board calibrations, -6 ppm with the
    true ones; docs/alignment.md). Residuals (2N,) are corrected prediction - tracked pixels,
    u and v interleaved per sample.
    """

    PER_TRACK = 6

    def __init__(self, tracks: list[_Track], platform_log: PlatformLog):
        self.tracks, self.log = tracks, platform_log
        self.t_mid = 0.5 * (min(tr.t[0] for tr in tracks) + max(tr.t[-1] for tr in tracks))
        self.slices = np.cumsum([0] + [tr.t.size for tr in tracks])
        self.uv = np.concatenate([tr.uv for tr in tracks])  # (N, 2)
        self.dt = np.concatenate([tr.t for tr in tracks]) - self.t_mid  # (N,)
        self.centre = self._per_sample(np.array([tr.uv.mean(axis=0) for tr in tracks]))  # (N, 2)

    def _per_sample(self, per_track: np.ndarray) -> np.ndarray:
        """(K, ...) per-track values -> (N, ...) per sample."""
        return np.repeat(per_track, np.diff(self.slices), axis=0)

    def platform_times(self, x) -> np.ndarray:
        return x[0] + (1.0 + x[1] * 1e-6) * self.dt

    def predict(self, tp: np.ndarray) -> np.ndarray:
        """Predicted pixels (N, 2), uncorrected."""
        return np.concatenate([tr.predict(self.log, tp[a:b]) for tr, a, b in
                               zip(self.tracks, self.slices[:-1], self.slices[1:])])

    def _track_terms(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Biases (N, 2) and gains (N, 2, 2) per sample."""
        per = np.asarray(x[2:]).reshape(-1, self.PER_TRACK)
        return self._per_sample(per[:, :2]), self._per_sample(per[:, 2:].reshape(-1, 2, 2))

    def residuals(self, x) -> np.ndarray:
        p = self.predict(self.platform_times(x))
        b, E = self._track_terms(x)
        return (p + b + np.einsum("nij,nj->ni", E, p - self.centre) - self.uv).ravel()

    def jacobian(self, x) -> np.ndarray:
        """(2N, 2 + 6K): time columns from d(pixel)/d(platform time), then each track's bias and gain columns."""
        tp = self.platform_times(x)
        p = self.predict(tp)
        _, E = self._track_terms(x)
        rate = (self.predict(tp + DERIV_H) - self.predict(tp - DERIV_H)) / (2 * DERIV_H)  # (N, 2)
        rate = (rate + np.einsum("nij,nj->ni", E, rate)).ravel()
        d = p - self.centre
        J = np.zeros((rate.size, x.size))
        J[:, 0] = rate
        J[:, 1] = rate * np.repeat(self.dt, 2) * 1e-6
        for k, (a, b) in enumerate(zip(self.slices[:-1], self.slices[1:])):
            c = 2 + self.PER_TRACK * k
            J[2 * a:2 * b:2, c] = 1.0
            J[2 * a + 1:2 * b:2, c + 1] = 1.0
            J[2 * a:2 * b:2, c + 2:c + 4] = d[a:b]
            J[2 * a + 1:2 * b:2, c + 4:c + 6] = d[a:b]
        return J


def _on_intra_timing(tracks: list[_Track], predicted: np.ndarray) -> list[_Track] | None:
    """The tracks with their predicted pictures' pixels on the intra pictures' timing
    (pipeline/codec_lag.py); None when there is no picture lag to take out.

    predicted (N, 2): the fitted pixels of all tracks' samples in order. One pass suffices
    here: the fit's offset, drift and per-track terms cannot follow single frames, so the
    intra pictures do not pull it (on sea5 the boom tip lagged 2.7-4.9 ms in v on P pictures).
    """
    rows = pd.DataFrame({"cam": np.repeat(np.arange(len(tracks)), [tr.t.size for tr in tracks]), "role": 0,
                         "t_s": np.concatenate([tr.t for tr in tracks]),
                         "picture": np.concatenate([tr.picture for tr in tracks]),
                         "u_px": np.concatenate([tr.uv[:, 0] for tr in tracks]),
                         "v_px": np.concatenate([tr.uv[:, 1] for tr in tracks])})
    if not has_picture_types(rows):
        return None
    lags, velocity = lags_to_take_out(rows, predicted)
    for lag in lags:
        log.info("alignment: %s/%s, %s pictures lead the intra ones by %+.2f / %+.2f ms (u / v, std %.2f / %.2f "
                 "ms): taken out", tracks[lag.camera].camera, tracks[lag.camera].marker, lag.picture,
                 *(1e3 * lag.lead_s), *(1e3 * lag.std_s))
    if not lags:
        return None
    uv = on_intra_timing(rows, velocity, lags)[["u_px", "v_px"]].to_numpy(float)
    bounds = np.cumsum([0] + [tr.t.size for tr in tracks])
    return [dataclasses.replace(tr, uv=uv[a:b]) for tr, a, b in zip(tracks, bounds[:-1], bounds[1:])]


def _refine(tracks: list[_Track], platform_log: PlatformLog, coarse: Coarse,
            drift_ppm: float) -> tuple[AlignmentResult, np.ndarray]:
    """Robust least squares on the pixel residuals from the coarse offset (soft_l1, x_scale="jac");
    and the fitted pixels (N, 2) of all tracks' samples in order."""
    model = _PixelModel(tracks, platform_log)
    x0 = np.r_[coarse.offset_s + (1 + drift_ppm * 1e-6) * model.t_mid, drift_ppm,
               np.zeros(model.PER_TRACK * len(tracks))]
    r0 = model.predict(model.platform_times(x0)) - model.uv
    per_track = x0[2:].reshape(-1, model.PER_TRACK)  # a view: the biases start at minus the median residual
    per_track[:, :2] = -np.array([np.median(r0[a:b], axis=0) for a, b in zip(model.slices[:-1], model.slices[1:])])
    r0 = model.residuals(x0)
    f_scale = float(max(2.5 * 1.4826 * np.median(np.abs(r0 - np.median(r0))), 0.05))  # px, 2.5 robust sigma
    res = least_squares(model.residuals, x0, jac=model.jacobian, method="trf", loss="soft_l1", f_scale=f_scale,
                        x_scale="jac")
    cov = _cluster_covariance(model, res.x, res.fun, f_scale)
    a, drift = res.x[0], res.x[1]
    grad = np.array([1.0, -1e-6 * model.t_mid])  # offset = a - (1 + drift 1e-6) t_mid
    resid = res.fun.reshape(-1, 2)
    r2, inlier = _explained(model, resid)
    if r2 < MIN_R2:
        raise StageError(f"{platform_log.label()}: the tracked pivot/deck markers do not follow the logged motion "
                         f"(it explains {r2:.0%} of their pixel motion at the best offset): check the log, the "
                         "calibration and the marker positions, or set [alignment] method = \"manual\"")
    extra = {
        "residual_px": float(np.sqrt(np.mean(resid[inlier] ** 2))), "n_samples": int(resid.shape[0]),
        "n_outliers": int((~inlier).sum()), "correlation_peak": coarse.peak,
        "sidelobe_ratio": coarse.sidelobe_ratio, "motion_px": coarse.motion_px, "explained_r2": r2,
        "tracks": [f"{tr.camera}/{tr.marker}" for tr in tracks], "coarse_offset_s": coarse.offset_s,
        "bias_px": {f"{tr.camera}/{tr.marker}": res.x[2 + 6 * k:4 + 6 * k].tolist() for k, tr in enumerate(tracks)},
        "gain": {f"{tr.camera}/{tr.marker}": res.x[4 + 6 * k:8 + 6 * k].reshape(2, 2).tolist()
                 for k, tr in enumerate(tracks)},
        "nfev": int(res.nfev),
        # the clock error at camera time t has variance offset_std_mid_s^2 + ((t - t_mid_s) drift_std 1e-6)^2
        # (a and the drift are fitted about t_mid, nearly uncorrelated): the reconstruction's timing std
        "t_mid_s": float(model.t_mid), "offset_std_mid_s": float(np.sqrt(cov[0, 0])),
    }
    return AlignmentResult("auto", float(a - (1.0 + drift * 1e-6) * model.t_mid),
                           float(np.sqrt(grad @ cov[:2, :2] @ grad)), float(drift), float(np.sqrt(cov[1, 1])),
                           float(r2 * (1.0 - coarse.sidelobe_ratio)), extra), model.uv + resid


def _cluster_covariance(model: _PixelModel, x: np.ndarray, fun: np.ndarray, f_scale: float) -> np.ndarray:
    """Sandwich covariance of x with the samples of one camera time as a cluster, (p, p), the clusters'
    scores correlated over HAC_S (Bartlett weights, Newey-West).

    The log's own noise moves every marker seen at one instant together, so those
    residuals are not independent; the plain (J^T J)^-1 s^2 then claims several times too
    small an error. A tracked centre also errs slowly (an inter-frame codec's errors stay
    correlated for a few pictures, the tracker's for a second: docs/reconstruction.md), so
    neighbouring clusters are not independent either: on four 12 s sea5 mp4v seeds the drift's
    errors were 1.75 times its clusters-only std in rms (z -1.8, +0.3, -3.0, -0.3; now 1.17).
    Robust (soft_l1) weights w = rho'(z) enter both bread and meat.
    """
    J = model.jacobian(x)
    w = 1.0 / np.sqrt(1.0 + (fun / f_scale) ** 2)
    bread = np.linalg.pinv(J.T @ (w[:, None] * J))
    t = np.repeat(model.dt, 2)
    cluster = np.floor((t - t.min()) / CLUSTER_S).astype(int)
    scores = np.zeros((cluster.max() + 1, x.size))
    np.add.at(scores, cluster, (w * fun)[:, None] * J)
    n_c = scores.shape[0]
    clusters = scores.T @ scores
    meat = clusters.copy()
    lags = int(round(HAC_S / CLUSTER_S))
    for lag in range(1, min(lags, n_c - 1) + 1):
        cross = scores[lag:].T @ scores[:-lag]
        meat += (1.0 - lag / (lags + 1.0)) * (cross + cross.T)
    cov, independent = (bread @ m @ bread * n_c / max(n_c - x.size, 1) for m in (meat, clusters))
    # an oscillating motion's scores alternate in sign, and the Bartlett sum then shrinks the std below the
    # clusters' own: the std is never taken below that (the correlations stay the HAC's)
    scale = np.sqrt(np.maximum(np.diag(independent), np.diag(cov)) / np.maximum(np.diag(cov), 1e-300))
    return cov * np.outer(scale, scale)


def _explained(model: _PixelModel, resid: np.ndarray) -> tuple[float, np.ndarray]:
    """Fraction of the tracked pixel variance the fit explains, over the inliers; inlier mask (N,).

    Inliers: residual norm within 5 robust sigma (the median of a 2-D Rayleigh is 1.1774 sigma).
    """
    norm = np.hypot(resid[:, 0], resid[:, 1])
    inlier = norm <= 5.0 * max(1.4826 * np.median(norm) / 1.1774, 1e-9)
    means = np.concatenate([np.broadcast_to(model.uv[a:b].mean(0), (b - a, 2))
                            for a, b in zip(model.slices[:-1], model.slices[1:])])
    spread = np.sum((model.uv - means)[inlier] ** 2)
    return float(np.clip(1.0 - np.sum(resid[inlier] ** 2) / max(spread, 1e-300), 0.0, 1.0)), inlier
