"""A results folder's artifacts (contract Outputs table) read for the recording and the report.

Every artifact is optional here: the recording and the report describe what exists and
say why the rest is missing (``Results.missing``), so a run without a platform log, without
a fit or with a single pendulum still gets both. The artifacts are never modified.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration, load_calibration
from pipeline.errors import InputError
from pipeline.model.geometry import rig_points
from pipeline.model.motion import PlatformMotion, log_motion, still_motion
from pipeline.platform_log import platform_time, read_platform_log
from pipeline.session import ANGLES, Session

log = logging.getLogger(__name__)

_CSV = {"tracks": "tracks.csv", "angles": "angles.csv", "aligned": "aligned.csv", "simulation": "simulation.csv"}
_JSON = {"alignment": "alignment.json", "fit": "fit.json", "error_budget": "error_budget.json"}


@dataclass
class Results:
    """The artifacts of one results folder; a missing one is None with its reason in ``missing``."""

    dir: Path
    calibrations: dict[str, CameraCalibration] = field(default_factory=dict)
    tracks: pd.DataFrame | None = None
    angles: pd.DataFrame | None = None
    aligned: pd.DataFrame | None = None
    simulation: pd.DataFrame | None = None
    alignment: dict | None = None
    fit: dict | None = None
    error_budget: dict | None = None
    missing: dict[str, str] = field(default_factory=dict)

    def measured_angles(self) -> tuple[str, ...]:
        """Angles (ANGLES order) with at least one finite measured value."""
        if self.angles is None:
            return ()
        return tuple(a for a in ANGLES if f"{a}_deg" in self.angles
                     and np.isfinite(self.angles[f"{a}_deg"].to_numpy(float)).any())


def load_results(results_dir: Path, session: Session) -> Results:
    """Read every artifact present in ``results_dir``; unreadable ones are logged and skipped."""
    res = Results(dir=Path(results_dir))
    for cam in session.cameras:
        # the refine stage's calibration is what the angles were computed with; the board one before it ran
        path = res.dir / "calibration" / f"{cam.name}.json"
        if not path.exists():
            path = res.dir / "calibration" / "board" / f"{cam.name}.json"
        try:
            res.calibrations[cam.name] = load_calibration(path)
        except InputError as exc:
            res.missing[f"calibration/{cam.name}.json"] = str(exc)
    for name, file in _CSV.items():
        setattr(res, name, _read(res, file, lambda p: pd.read_csv(p)))
    for name, file in _JSON.items():
        setattr(res, name, _read(res, file, lambda p: json.loads(p.read_text(encoding="utf-8"))))
    return res


def _read(res: Results, file: str, reader):
    path = res.dir / file
    if not path.exists():
        res.missing[file] = f"{file} was not produced (stage not run or failed)"
        return None
    try:
        return reader(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        log.warning("%s: unreadable (%s); left out", path, exc)
        res.missing[file] = f"{file} is unreadable ({exc})"
        return None


def simulated_at(res: Results, t_s: np.ndarray) -> pd.DataFrame | None:
    """The fitted simulation linearly interpolated at camera times t_s (N,); NaN outside its span."""
    if res.simulation is None:
        return None
    sim = res.simulation
    ts = sim["t_s"].to_numpy(float)
    out = {"t_s": t_s}
    for a in ANGLES:
        col = f"{a}_deg"
        y = sim[col].to_numpy(float) if col in sim else np.full(ts.size, np.nan)
        out[col] = np.interp(t_s, ts, y, left=np.nan, right=np.nan)
    return pd.DataFrame(out)


def residuals(res: Results) -> pd.DataFrame | None:
    """Measured minus simulated (deg) at the measured rows: columns t_s and ANGLE_deg, (N, 5)."""
    if res.angles is None or res.simulation is None:
        return None
    t = res.angles["t_s"].to_numpy(float)
    sim = simulated_at(res, t)
    out = {"t_s": t}
    measured = _measured_mask(res.angles)
    for a in ANGLES:
        col = f"{a}_deg"
        r = res.angles[col].to_numpy(float) - sim[col].to_numpy(float) if col in res.angles else np.full(t.size, np.nan)
        out[col] = np.where(measured, r, np.nan)
    return pd.DataFrame(out)


def _measured_mask(angles: pd.DataFrame) -> np.ndarray:
    """Rows whose angles some camera saw (bridged rows are filter output, not a measurement)."""
    if "status" not in angles:
        return np.ones(len(angles), bool)
    return (angles["status"].astype(str) == "measured").to_numpy()


LOG_MARGIN_S = 2.0  # of log kept beyond the camera times asked for: the smoothing spline's ends settle in it


def platform_motion(session: Session, alignment: dict | None, t_camera: np.ndarray) -> PlatformMotion:
    """The platform's motion on the camera clock over the times t_camera (n,): the log through the
    alignment, else still. Only the log's stretch around those times is used: a logger left running
    for an hour (720 000 rows at 200 Hz) made the smoothing spline of the whole log run for over 15 min."""
    if session.platform.log is None or not session.platform.log.exists():
        return still_motion()
    offset = (alignment or {}).get("offset_s") or 0.0
    drift = (alignment or {}).get("drift_ppm") or 0.0
    ends = platform_time(np.array([np.nanmin(t_camera), np.nanmax(t_camera)]), offset, drift)
    stretch = read_platform_log(session.platform.log).cropped(ends[0] - LOG_MARGIN_S, ends[1] + LOG_MARGIN_S)
    # the log as the reconstruction used it (smoothed when sampled much faster than the camera)
    return log_motion(stretch.as_camera_sees_it(session.frame_interval_s), offset, drift)


def rig_trajectory(session: Session, motion: PlatformMotion, t: np.ndarray, q_deg: np.ndarray) -> dict[str, np.ndarray]:
    """World positions of the rig's points at camera times t (N,), each (N, 3).

    q_deg: (N, 4) theta1, psi1, theta2, psi2 in degrees (NaN for an unmeasured angle).
    Keys: A, M (hook), K (payload, NaN for a single pendulum), and C, J, Q when the rig has pulleys.
    """
    rig = session.rig
    A = motion.point(rig.suspension_point_m, t)
    M, K = rig_points(A, np.radians(q_deg), rig.main_cable_m, rig.link_cable_m)
    points = {"A": A, "M": M, "K": K}
    if rig.pulleys is not None:
        points.update(C=motion.point(rig.pulleys.C, t), J=motion.point(rig.pulleys.J, t),
                      Q=motion.point(rig.pulleys.Q, t))
    return points


def angle_matrix(frame: pd.DataFrame, suffix: str = "_deg") -> np.ndarray:
    """(N, 4) array of the four ANGLE{suffix} columns; NaN where a column is absent."""
    return np.stack([frame[f"{a}{suffix}"].to_numpy(float) if f"{a}{suffix}" in frame
                     else np.full(len(frame), np.nan) for a in ANGLES], axis=1)
