"""The fit's data: the window of measured angles, its excitation and clock, and the start state.

Everything the grey-box fit (pipeline/fit.py) takes from aligned.csv, the platform log and the
alignment before it solves, on time since the window's first sample (see from_window_start).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.errors import DataError, StageError
from pipeline.frames import inter_frame_codec
from pipeline.fit_motion import excitation_motion
from pipeline.model import sinusoidal_motion, still_motion
from pipeline.model.motion import PlatformMotion
from pipeline.model.nbkin import KIND_SINE
from pipeline.platform_log import PlatformLog, check_coverage
from pipeline.reconstruct_inputs import platform_pose
from pipeline.session import ANGLES

log = logging.getLogger(__name__)

STD_FLOOR_DEG = 0.02  # no sample weighs more than 1 / 0.02 deg
# Prior std of each angle's lag when a camera's video predicts frames from earlier ones: the picture
# lag the reconstruction cannot take out (the intra pictures' own, or all of it on records too short
# to measure it). Four 12 s sea5 mp4v seeds (benchmarks/bench_honesty.py), reconstructed angles against
# the truth: theta1 / psi1 / theta2 / psi2 lagged by 0.3-0.8 / 0.2-0.9 / 1.1-1.8 / -1.1-1.4 ms.
INTER_FRAME_LAG_PRIOR_S = 1.5e-3
INITIAL_WINDOW_S = 0.5  # the start state is a cubic fitted to this much of the record


@dataclass(frozen=True)
class FitData:
    """The window's samples: t (N,) camera clock, y (N, 4) deg (NaN where unmeasured), w (N, 4) 1/std."""

    t: np.ndarray
    y: np.ndarray
    w: np.ndarray


def window(session, aligned: pd.DataFrame) -> FitData:
    """Samples inside session.fit.window_s (default: the whole record), sorted by time."""
    missing = [c for c in ("t_s", *(f"{a}_deg" for a in ANGLES)) if c not in aligned.columns]
    if missing:
        raise DataError(f"aligned.csv: missing column(s) {', '.join(missing)}")
    frame = aligned.sort_values("t_s")
    t = frame["t_s"].to_numpy(float)
    lo, hi = session.fit.window_s or (t.min(), t.max())
    keep = (t >= lo) & (t <= hi)
    if keep.sum() < 10:
        raise StageError(f"{session.toml_path}: key 'fit.window_s': fewer than 10 samples in [{lo:g}, {hi:g}] s")
    if lo < t.min() - 0.5 * session.frame_interval_s or hi > t.max() + 0.5 * session.frame_interval_s:
        log.warning("%s: key 'fit.window_s' [%g, %g] s reaches beyond the record (%.3f to %.3f s): fitting %.3f to "
                    "%.3f s", session.toml_path, lo, hi, t.min(), t.max(), t[keep].min(), t[keep].max())
    y = frame[[f"{a}_deg" for a in ANGLES]].to_numpy(float)[keep]
    std = np.column_stack([frame[f"{a}_std_deg"].to_numpy(float) if f"{a}_std_deg" in frame else np.full(t.size, np.nan)
                           for a in ANGLES])[keep]
    std = np.where(np.isfinite(std), std, np.nanmedian(std) if np.isfinite(std).any() else 0.1)
    return FitData(t[keep], y, 1.0 / np.maximum(std, STD_FLOOR_DEG))


def excitation(session, platform_log, alignment, data: FitData):
    """(motion, (offset_s, drift_ppm) or None, label, log smoothing summary or None).

    The aligned log (denoised, fit_motion.py), else [simulation.excitation], else still.
    """
    if platform_log is not None and alignment and alignment.get("offset_s") is not None:
        offset, drift = float(alignment["offset_s"]), float(alignment.get("drift_ppm") or 0.0)
        motion, smoothing = excitation_motion(platform_log, offset, drift, data.t[0], data.t[-1])
        return motion, (offset, drift), "platform_log", smoothing
    if platform_log is not None:
        log.warning("%s: fit without an alignment; the platform log is not used", session.toml_path)
    if not session.simulation.excitation.is_zero:
        return sinusoidal_motion(session.simulation.excitation), None, "simulation.excitation", None
    return still_motion(), None, "still", None


def covered(data: FitData, platform_log: PlatformLog, offset: float, drift: float,
            motion_span: tuple[float, float], rig) -> FitData:
    """The samples the log covers (check_coverage: an error below 90 %) and the excitation spans,
    in the longest stretch free of the log's untrusted gaps (reconstruct_inputs.platform_pose).

    motion_span: the camera-clock span of the denoised excitation, whose block means start and
    end up to half a block inside the log: without it a log that starts inside the video left the
    simulation's first tens of ms on a held pose, with a warning on every fit. An untrusted gap's
    fill drives the simulation with a guess that stays in the swing after it (sweep 7: 0.6 s of
    a 1 deg wrong roll moves A by 4 cm), so the fit does not simulate through one.
    """
    c0, c1 = check_coverage(platform_log, data.t[0], data.t[-1], offset, drift)
    keep = (data.t >= max(c0, motion_span[0])) & (data.t <= min(c1, motion_span[1]))
    spans = platform_pose(platform_log, (offset, drift), np.asarray(rig.suspension_point_m, float),
                          rig.main_cable_m).untrusted_spans()
    if spans:
        edges = np.array([-np.inf, *np.ravel(spans), np.inf]).reshape(-1, 2)  # the stretches between the gaps
        counts = [np.sum(keep & (data.t > a) & (data.t < b)) for a, b in edges]
        a, b = edges[int(np.argmax(counts))]
        keep &= (data.t > a) & (data.t < b)
        if not keep.any():
            raise DataError(f"{platform_log.label()}: no measured angle outside the log's untrusted gaps to fit")
        log.warning("%s: the fit simulates only camera time %.3f to %.3f s, the longest stretch without an "
                    "untrusted gap in the log", platform_log.label(), data.t[keep][0], data.t[keep][-1])
    return FitData(data.t[keep], data.y[keep], data.w[keep])


def initial_state(data: FitData) -> tuple[np.ndarray, np.ndarray]:
    """Angles (4,) deg and rates (4,) deg/s at data.t[0] from a cubic through the first samples."""
    q0, qd0 = np.zeros(4), np.zeros(4)
    head = data.t <= data.t[0] + INITIAL_WINDOW_S
    for i in range(4):
        ok = head & np.isfinite(data.y[:, i])
        if ok.sum() >= 6:
            c = np.polyfit(data.t[ok] - data.t[0], data.y[ok, i], 3)
            q0[i], qd0[i] = c[3], c[2]
    return q0, qd0


def from_window_start(data: FitData, motion: PlatformMotion, clock: tuple[float, float] | None, t_ref: float):
    """The window, its excitation and its clock on time since t_ref (camera clock - t_ref).

    The simulations then integrate from t = 0 whatever the camera clock counts: from Unix time
    (t ~ 1.8e9 s, whose spacing is 2.4e-7 s) every step's time was rounded, the finite-difference
    Jacobian took that noise for the parameters' effect, and the damping came out 76 % low (z -5.8);
    rebased, within 10 % as on the same session's other clocks.
    """
    if clock is not None:
        clock = (clock[0] + (1.0 + clock[1] * 1e-6) * t_ref, clock[1])  # same platform time at each sample
        motion = motion.retimed(*clock)
    elif motion.kind == KIND_SINE:
        motion = motion.retimed(t_ref, 0.0)  # the sinusoid keeps its phase on the camera clock
    return FitData(data.t - t_ref, data.y, data.w), motion, clock


def offset_prior(aligned: pd.DataFrame, data: FitData, t_ref: float) -> np.ndarray:
    """Prior std (4,) deg of each angle's measurement offset: the rms over the window of the
    reconstruction's calibration std (``<angle>_std_calib_deg``, an angles.csv extension);
    0 (no offset) for an angle without that column or without measurements."""
    inside = aligned["t_s"].between(t_ref + data.t[0], t_ref + data.t[-1])  # data.t: since t_ref
    prior = np.zeros(4)
    for i, a in enumerate(ANGLES):
        col = f"{a}_std_calib_deg"
        if col in aligned and np.isfinite(data.y[:, i]).any():
            v = aligned.loc[inside, col].to_numpy(float)
            v = v[np.isfinite(v)]
            prior[i] = float(np.sqrt(np.mean(v ** 2))) if v.size else 0.0
    return prior


def lag_prior(session, data: FitData) -> np.ndarray:
    """Prior std (4,) s of each measured angle's lag: INTER_FRAME_LAG_PRIOR_S when some camera's
    video predicts frames from earlier ones (frames.inter_frame_codec), else 0 (no lag term)."""
    try:
        inter = any(inter_frame_codec(c) for c in session.cameras)
    except DataError:
        inter = False
    measured = np.isfinite(data.y).any(axis=0)
    return np.where(measured & inter, INTER_FRAME_LAG_PRIOR_S, 0.0)
