"""Image-acquisition error budget (error_budget.json): what the imaging chain alone costs.

The fitted motion (simulation.csv; else the measured angles) is taken as the truth of a
closed-loop twin (pipeline/error_budget_twin.py): re-rendered through the session's own
calibrated cameras at the session's frame times, tracked and reconstructed by the
pipeline itself, then compared with that known truth. Sources are found by toggling one
effect at a time, mostly at the track level where a run costs one reconstruction. The
total is compared with the fit's residual: measurement share = total^2 / residual^2.
docs/error-budget.md has the method, the assumptions and the checks.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.error_budget_twin import Twin, add_pixel_noise, exact_tracks, render_twin
from pipeline.errors import StageError
from pipeline.frames import frame_index, open_frames
from pipeline.log_once import demoted
from pipeline.platform_log import read_platform_log
from pipeline.reconstruct import reconstruct
from pipeline.reconstruct_inputs import measurement_rows, nominal_k, pixel_noise_guess
from pipeline.reconstruct_std import board_corners, perturbed_calibrations
from pipeline.report.artifacts import Results, angle_matrix, load_results, platform_motion, residuals
from pipeline.session import ANGLES, Session
from pipeline.synth.render import Imaging
from pipeline.synth.rig import trajectory_from_samples
from pipeline.track import track_session

log = logging.getLogger(__name__)

SOURCES = ("pixel_noise", "calibration", "sphere_bias", "motion_blur", "timing_jitter", "dropped_frames",
           "clock_alignment")
TRIM_S = 0.5  # filter start-up and end effects left out of every RMS
MIN_TWIN_S = 2.0
MEDIAN_CHI2_1 = 0.4549  # median of a chi-square with one degree of freedom


# the stages a twin runs again: their warnings are the twin's (or were the session's, said already)
TWIN_LOGGERS = ("pipeline.reconstruct", "pipeline.reconstruct_inputs", "pipeline.reconstruct_std",
                "pipeline.reconstruct_grazing", "pipeline.codec_lag", "pipeline.ukf_filter", "pipeline.track",
                "pipeline.frames", "pipeline.platform_log")


def estimate_error_budget(session: Session, results_dir: Path, *, twin_duration_s: float = 6.0,
                          calibration_draws: int = 8, seed: int = 0, work_dir: Path | None = None) -> dict:
    """The error_budget.json content for the artifacts in results_dir (see module docstring)."""
    with demoted("error budget twin: ", TWIN_LOGGERS):
        return _budget(session, Path(results_dir), twin_duration_s, calibration_draws, seed, work_dir)


def _budget(session: Session, results_dir: Path, twin_duration_s: float, calibration_draws: int, seed: int,
            work_dir: Path | None) -> dict:
    res = load_results(results_dir, session)
    twin, window = build_twin(session, res, twin_duration_s)
    plog = read_platform_log(session.platform.log) if session.platform.log and session.platform.log.exists() else None
    def run(s, tracks, cals=None):
        try:
            return _rms_errors(twin, window, reconstruct(s, tracks, cals or twin.calibrations, plog, res.alignment).angles)
        except StageError as exc:  # its message names the twin's own inputs, not the session's (sweep 6)
            raise StageError(f"error budget: the closed-loop twin (the fitted motion re-rendered through the session's "
                             f"cameras) could not be reconstructed: {exc}; check the fit (fit.json)") from None
    rng = np.random.default_rng(seed)
    sigma = session_pixel_noise(session, res.tracks, twin.calibrations)
    with tempfile.TemporaryDirectory(prefix="twin_", dir=work_dir) as tmp:
        full = render_twin(twin, Path(tmp) / "full", Imaging(), seed)
        full_tracks = _windowed(track_session(full, twin.calibrations), window)
        topup = {c: float(np.sqrt(max(0.0, sigma[c] ** 2 - s ** 2)))
                 for c, s in session_pixel_noise(full, full_tracks, twin.calibrations).items()}
        e_full = run(full, add_pixel_noise(full_tracks, topup, rng))
        clean = render_twin(twin, Path(tmp) / "clean", Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, substeps=1),
                            seed, blur=False, nominal=True)
        e_clean = run(clean, _windowed(track_session(clean, twin.calibrations), window))
    # Track level, common random numbers: every run draws the same pixel noise, so an effect's
    # excess over the noise-only run is the effect, not a different noise sample.
    noisy = lambda **kw: exact_tracks(twin, sigma_px=sigma, rng=np.random.default_rng(seed), **kw)  # noqa: E731
    e0, e_noise = run(session, exact_tracks(twin)), run(session, noisy())
    excess = lambda e, ref: {a: float(np.sqrt(max(0.0, e[a] ** 2 - ref[a] ** 2))) for a in ref}  # noqa: E731
    boards = {c: board_corners(session, c) for c in twin.calibrations}
    cal_ms = [run(session, noisy(calibrations=perturbed_calibrations(twin.calibrations, rng, boards)))
              for _ in range(calibration_draws)]
    cal_mc = {a: calibration_rms([e[a] for e in cal_ms], e_noise[a]) for a in e0}
    cal_record, clock_record = record_std_rms(res.angles, "calib"), record_std_rms(res.angles, "timing")
    sources = {
        "pixel_noise": excess(e_noise, e0),
        "calibration": {a: cal_record.get(a, cal_mc[a]) for a in e0},
        "sphere_bias": excess(e_clean, e0),
        "motion_blur": excess(run(session, noisy(blur=True)), e_noise),
        "timing_jitter": excess(run(session, noisy(jitter=True)), e_noise),
        "dropped_frames": excess(run(session, noisy(drops=True)), e_noise),
        # the twin is aligned exactly; the estimated clock relation's own error, propagated per frame
        "clock_alignment": {a: clock_record.get(a, 0.0) for a in e0},
    }
    total = {a: float(np.sqrt(e_full[a] ** 2 + sources["calibration"][a] ** 2 + sources["clock_alignment"][a] ** 2))
             for a in e0}
    out = _budget_json(res, twin, window, total, sources, e_full, e0, sigma)
    out["calibration_monte_carlo_deg"] = cal_mc
    out["calibration_term"] = "linear, whole record" if cal_record else "monte carlo, twin window"
    return out


def record_std_rms(angles: pd.DataFrame, part: str) -> dict[str, float]:
    """A systematic error's RMS angle effect (deg) over the whole record: the RMS of angles.csv's
    ``*_std_<part>_deg`` ("calib": the calibration's, "timing": the clock alignment's, each
    propagated linearly at every frame); {} without those columns.

    Why not the calibration's Monte Carlo alone: how much a calibration error moves an angle
    depends on where the rig is in the images, which a moving platform changes over the record
    (sea5: 0.025 deg rms over the twin's first 6 s, 0.05-0.09 deg later), and 8 draws scatter it
    by ~50 %. The Monte Carlo over the twin window stays in the JSON as the check on the
    linearisation.
    """
    out = {}
    for a in ANGLES:
        column = f"{a}_std_{part}_deg"
        if column in angles and np.isfinite(angles[column]).any():
            out[a] = float(np.sqrt(np.nanmean(angles[column].to_numpy(float) ** 2)))
    return out


def calibration_rms(draw_rms: list[float], noise_rms: float) -> float:
    """The calibration's RMS angle error (deg) from Monte Carlo draws.

    draw_rms (D,): each draw's RMS angle error; noise_rms: the same run's without a
    calibration error.

    A draw's excess b = sqrt(rms^2 - noise^2) is its systematic error, |N(0, s^2)| for a
    calibration error within the covariance, so s^2 = median(b^2) / MEDIAN_CHI2_1. The
    median, not the mean: where the board images left the distortion poorly determined, an
    occasional draw bends the image edges so far that the reconstruction fails (a 13.9 deg
    psi2 from one of four draws on a 48 %-coverage camera); that draw says the tails are
    heavy, not what the typical error is.
    """
    excess_sq = np.maximum(np.square(draw_rms) - noise_rms ** 2, 0.0)
    return float(np.sqrt(np.median(excess_sq) / MEDIAN_CHI2_1))


def build_twin(session: Session, res: Results, duration_s: float) -> tuple[Twin, tuple[float, float]]:
    """The twin over the first duration_s of the record, and its window (t0, t1) on the camera clock."""
    missing = [c.name for c in session.cameras if c.name not in res.calibrations]
    if res.tracks is None or res.angles is None or missing:
        raise StageError(f"error budget: needs tracks.csv, angles.csv and every camera's calibration in {res.dir} "
                         f"(missing: {', '.join(missing + [k for k in ('tracks.csv', 'angles.csv') if k in res.missing])})")
    truth = res.simulation if res.simulation is not None else res.angles
    t0 = float(res.angles["t_s"].min())
    window = (t0, min(t0 + duration_s, float(res.angles["t_s"].max())))
    if window[1] - window[0] < MIN_TWIN_S:
        raise StageError(f"error budget: the record is shorter than {MIN_TWIN_S:g} s")
    frames, gray = {}, {}
    for cam in session.cameras:
        idx = nominal_index(frame_index(cam, session.frame_interval_s), session.frame_interval_s)
        nominal = idx["frame"].to_numpy() * session.frame_interval_s  # by index: jitter never drops a frame
        frames[cam.name] = idx[(nominal >= window[0] - 1e-9) & (nominal <= window[1] + 1e-9)].reset_index(drop=True)
        first = next((f.image for f in open_frames(cam, session.frame_interval_s) if f.image is not None), None)
        gray[cam.name] = first is not None and first.ndim == 2
    exposure = {c.name: c.exposure_s if c.exposure_s is not None else Imaging().exposure_s for c in session.cameras}
    motion = platform_motion(session, res.alignment, res.angles["t_s"].to_numpy(float))
    twin = Twin(session, res.calibrations, motion, _trajectory(truth), frames, exposure, gray)
    return twin, window


def nominal_index(index: pd.DataFrame, frame_interval_s: float) -> pd.DataFrame:
    """frame_index rows (frame, t_s) with ``frame`` the nominal index k of k * frame_interval_s nearest t_s.

    That is the counter itself when t_s = counter * interval (timestamps jittering by less
    than half a frame); a camera whose counters start elsewhere than its clock (counters from
    1000, timestamps from 0 s) gets the indices of its times, where the reconstruction's grid
    is (pipeline/reconstruct_inputs.build_timeline). A second frame nearest the same k is left out.
    """
    k = nominal_k(index["t_s"].to_numpy(float), frame_interval_s)
    return index.assign(frame=k).drop_duplicates("frame").reset_index(drop=True)


def _trajectory(frame: pd.DataFrame):
    """The true motion for the twin: a cubic spline through the angle rows (those with every
    measured angle finite); an angle never measured (single pendulum) stays NaN."""
    q = np.radians(angle_matrix(frame))
    used = ~np.isnan(q).all(axis=0)
    rows = np.isfinite(q[:, used]).all(axis=1)
    return trajectory_from_samples(frame["t_s"].to_numpy(float)[rows], q[rows])


def session_pixel_noise(session: Session, tracks: pd.DataFrame, calibrations: dict) -> dict[str, float]:
    """Pixel localization noise per camera (px) from the tracks' own residuals (4th differences)."""
    cams = list(calibrations)
    sigma = pixel_noise_guess(measurement_rows(session, tracks, cams, use_pivot=False), len(cams))
    return dict(zip(cams, sigma.tolist()))


def _windowed(tracks: pd.DataFrame, window: tuple[float, float]) -> pd.DataFrame:
    return tracks[(tracks["t_s"] >= window[0]) & (tracks["t_s"] <= window[1])].reset_index(drop=True)


def _rms_errors(twin: Twin, window: tuple[float, float], angles: pd.DataFrame) -> dict[str, float]:
    """RMS (deg) of reconstructed minus true angles over the window less TRIM_S at both ends."""
    t = angles["t_s"].to_numpy(float)
    keep = (t >= window[0] + TRIM_S) & (t <= window[1] - TRIM_S)
    truth = np.degrees(twin.trajectory(t[keep]))
    out = {}
    for i, a in enumerate(ANGLES):
        err = angles[f"{a}_deg"].to_numpy(float)[keep] - truth[:, i]
        if np.isfinite(err).any():
            out[a] = float(np.sqrt(np.nanmean(err ** 2)))
    return out


def fit_residual_rms(res: Results) -> dict[str, float]:
    """The fit's residual RMS per angle (deg): fit.json's rmse_deg, else measured minus simulated."""
    metrics = (res.fit or {}).get("metrics") or {}
    # a null entry: an angle the session does not have (a single pendulum's theta2, psi2)
    out = {a: float(m["rmse_deg"]) for a, m in metrics.items() if m and m.get("rmse_deg") is not None}
    r = residuals(res)
    if not out and r is not None:
        out = {a: float(np.sqrt(np.nanmean(r[f"{a}_deg"] ** 2))) for a in ANGLES if np.isfinite(r[f"{a}_deg"]).any()}
    return out


def _budget_json(res: Results, twin: Twin, window, total, sources, e_full, e0, sigma) -> dict:
    resid = fit_residual_rms(res)
    share = {a: float(np.clip(total[a] ** 2 / resid[a] ** 2, 0.0, 1.0)) for a in total if resid.get(a)}
    return {
        "angles": {a: {"total_deg": total[a], "sources": {s: sources[s][a] for s in SOURCES}} for a in total},
        "fit_residual_rms_deg": resid,
        "measurement_share": share,
        "method": ("closed-loop twin: the " + ("fitted simulation" if res.simulation is not None else "measured angles")
                   + " re-rendered through the session's calibrated cameras at its own frame times and exposure, "
                   "tracked and reconstructed by the pipeline; total = image twin (pixel noise topped up to the "
                   "session's tracking noise) with the calibration and clock-alignment terms added in quadrature; each source = "
                   "excess RMS of that effect alone over its reference run (docs/error-budget.md)"),
        "twin_duration_s": float(window[1] - window[0]),
        "twin_window_s": [float(window[0]), float(window[1])],
        "n_frames": int(sum(len(f) for f in twin.frames.values())),
        "trim_s": TRIM_S,
        "image_twin_deg": e_full,
        "baseline_deg": e0,
        "pixel_noise_px": sigma,
    }
