"""A tiny session and a results folder with plausible contract-format artifacts, for the
recording and report tests (written independently of the stages that normally make them).

Truth: theta = A sin(2 pi f t + phase) per angle; the simulation is the truth plus a small
known offset so that residuals are non-zero and checkable.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from calibration.io import CameraCalibration, save_calibration
from pipeline.model.geometry import rig_points, ship_to_world

DT = 0.04
N_FRAMES = 25
AMPL_DEG = np.array([8.0, 5.0, 10.0, 6.0])
SIM_OFFSET_DEG = np.array([0.5, -0.3, 0.4, 0.2])
A_S = np.array([1.18, 0.0, 2.21])
IMAGE_SIZE = (320, 240)


def true_angles(t: np.ndarray) -> np.ndarray:
    """(N,) s -> (N, 4) deg."""
    return AMPL_DEG * np.sin(2 * np.pi * 0.5 * t[:, None] + np.array([0.0, 0.7, 0.3, 1.1]))


def cameras(image_size=IMAGE_SIZE, focal_px: float = 220.0, rms_px: float = 0.2) -> list[CameraCalibration]:
    """Two cameras looking at the rig: cam0 from -y, cam1 from +x."""
    K = np.array([[focal_px, 0, image_size[0] / 2], [0, focal_px, image_size[1] / 2], [0, 0, 1]])
    out = []
    for name, centre, R in (
        ("cam0", [1.18, -3.5, 1.5], np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])),
        ("cam1", [4.7, 0.0, 1.5], np.array([[0, 1.0, 0], [0, 0, -1], [-1, 0, 0]])),
    ):
        rvec = cv2.Rodrigues(R)[0].ravel()
        out.append(CameraCalibration(name, image_size, K, np.zeros(5), rvec, -R @ np.array(centre), rms_px,
                                     extra={"quality": {"n_views": 12, "rms_px": 0.2}} if name == "cam0" else {}))
    return out


def write_session(folder: Path, double: bool = True, with_log: bool = True, n_frames: int = N_FRAMES,
                  cams: list[CameraCalibration] | None = None) -> Path:
    """session.toml, calibration files, PNG frames with drawn markers, platform.csv. Returns folder."""
    folder.mkdir(parents=True, exist_ok=True)
    rig = 'hook_mass_kg = 20.0\nmain_cable_m = 1.0\nsuspension_point_m = [1.18, 0.0, 2.21]\n'
    if double:
        rig += "payload_mass_kg = 20.0\nlink_cable_m = 0.5\n"
    text = (f'[session]\nname = "fake"\nframe_interval_s = {DT}\n\n[rig]\n{rig}\n'
            '[rig.pulleys_m]\nC = [1.67, 0.0, 2.30]\nJ = [0.84, -0.78, 2.15]\nQ = [0.84, 0.78, 2.15]\n\n'
            '[antiswing]\nenabled = true\nk_l = 0.5\npretension_n = 5.0\n\n')
    if with_log:
        text += '[platform]\nlog = "platform.csv"\n\n'
    t = np.arange(n_frames) * DT
    q = true_angles(t)
    for cal in cams or cameras():
        save_calibration(cal, folder / "calib" / f"{cal.camera}.json")
        _write_frames(folder / cal.camera, cal, t, q, double, with_log)
        text += f'[[camera]]\nname = "{cal.camera}"\nsource = "{cal.camera}"\ncalibration = "calib/{cal.camera}.json"\n\n'
    text += '[[marker]]\nname = "hook"\nrole = "hook"\nbgr = [40, 40, 200]\nradius_m = 0.05\n\n'
    if double:
        text += '[[marker]]\nname = "payload"\nrole = "payload"\nbgr = [200, 40, 40]\nradius_m = 0.05\n'
    (folder / "session.toml").write_text(text)
    if with_log:
        tp = np.arange(0, n_frames * DT + 1, 0.01)
        roll, pitch = platform_deg(tp)
        pd.DataFrame({"t_s": tp, "roll_deg": roll, "pitch_deg": pitch}).to_csv(
            folder / "platform.csv", index=False)
    return folder


def platform_deg(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fake platform log's roll and pitch (deg) at times t (N,), offset 0, drift 0."""
    return 2 * np.sin(t), np.cos(t)


def _points(t: np.ndarray, q_deg: np.ndarray, double: bool, with_log: bool) -> tuple[np.ndarray, np.ndarray]:
    """Hook and payload world positions (N, 3); A moves with the platform when there is a log."""
    roll, pitch = platform_deg(t) if with_log else (np.zeros_like(t), np.zeros_like(t))
    A = ship_to_world(A_S, np.radians(roll), np.radians(pitch))
    return rig_points(A, np.radians(q_deg), 1.0, 0.5 if double else None)


def _write_frames(folder: Path, cal: CameraCalibration, t, q, double, with_log) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    M, K = _points(t, q, double, with_log)
    for k in range(t.size):
        img = np.full((IMAGE_SIZE[1], IMAGE_SIZE[0], 3), 90, np.uint8)
        for p, bgr in ((M[k], (40, 40, 200)), (K[k], (200, 40, 40))):
            if np.isfinite(p).all():
                u, v = cal.project(p[None])[0]
                cv2.circle(img, (int(round(u)), int(round(v))), 5, bgr, -1)
        cv2.imwrite(str(folder / f"frame_{k:06d}.png"), img)
    pd.DataFrame({"frame": np.arange(t.size), "t_s": t}).to_csv(folder / "timestamps.csv", index=False)


def write_results(out: Path, double: bool = True, with_fit: bool = True, with_log: bool = True) -> Path:
    """Every contract artifact for the fake session, in ``out``. Returns out."""
    out.mkdir(parents=True, exist_ok=True)
    t = np.arange(N_FRAMES) * DT
    q = true_angles(t)
    if not double:
        q[:, 2:] = np.nan
    cams = cameras()
    for cal in cams:
        save_calibration(cal, out / "calibration" / f"{cal.camera}.json")
    _tracks(t, q, cams, double, with_log).to_csv(out / "tracks.csv", index=False)
    angles = pd.DataFrame({"t_s": t})
    for i, a in enumerate(("theta1", "psi1", "theta2", "psi2")):
        angles[f"{a}_deg"] = q[:, i]
    for i, a in enumerate(("theta1", "psi1", "theta2", "psi2")):
        angles[f"{a}_std_deg"] = np.where(np.isfinite(q[:, i]), 0.1 + 0.01 * i, np.nan)
    angles["status"] = ["bridged" if k == 10 else "measured" for k in range(t.size)]
    angles.to_csv(out / "angles.csv", index=False)
    aligned = angles.copy()
    aligned["roll_deg"], aligned["pitch_deg"] = platform_deg(t)
    aligned.to_csv(out / "aligned.csv", index=False)
    (out / "alignment.json").write_text(json.dumps(
        {"offset_s": 0.0, "offset_std_s": 0.002, "drift_ppm": 0.0, "drift_std_ppm": 1.0, "method": "auto",
         "quality": 0.93}))
    if with_fit:
        _fit_artifacts(out, t, q, double)
    return out


def _tracks(t, q, cams, double, with_log) -> pd.DataFrame:
    M, K = _points(t, q, double, with_log)
    rows = []
    for cal in cams:
        for name, P in (("hook", M), ("payload", K)) if double else (("hook", M),):
            uv = cal.project(P)
            for k in range(t.size):
                status = "missing" if k == 10 else ("rejected" if (k == 5 and name == "hook") else "ok")
                u, v = (np.nan, np.nan) if status == "missing" else uv[k]
                rows.append((k, t[k], cal.camera, name, u, v, 0.9, status))
    return pd.DataFrame(rows, columns=["frame", "t_s", "camera", "marker", "u_px", "v_px", "quality", "status"])


def _fit_artifacts(out: Path, t, q, double: bool) -> None:
    sim = pd.DataFrame({"t_s": t})
    for i, a in enumerate(("theta1", "psi1", "theta2", "psi2")):
        sim[f"{a}_deg"] = q[:, i] + SIM_OFFSET_DEG[i]
    sim.to_csv(out / "simulation.csv", index=False)
    fit = {
        "parameters": {
            "antiswing.k_l": {"value": 0.4871, "std": 0.0213, "bounds": [0.0, 2.0], "free": True},
            "rig.damping.theta1_n_m_s": {"value": 0.3125, "std": 0.011, "bounds": [0.0, 5.0], "free": True},
            "rig.main_cable_m": {"value": 1.0, "std": None, "bounds": None, "free": False},
        },
        # as pipeline.fit writes them: null for the angles a single pendulum does not have
        "metrics": {a: {"rmse_deg": float(abs(SIM_OFFSET_DEG[i])), "fit_percent": 91.5 + i, "max_abs_deg": 0.7}
                    if double or i < 2 else None for i, a in enumerate(("theta1", "psi1", "theta2", "psi2"))},
        "swing_reduction_percent": {"theta1": 88.0},
        "settling_time_s": {"theta1": 12.5},
    }
    (out / "fit.json").write_text(json.dumps(fit))
    budget = {
        "angles": {a: {"total_deg": 0.12, "sources": {"pixel_noise": 0.08, "calibration": 0.07, "sphere_bias": 0.03,
                                                       "motion_blur": 0.02, "timing_jitter": 0.01, "dropped_frames": 0.01}}
                   for a in ("theta1", "psi1", "theta2", "psi2")},
        "fit_residual_rms_deg": {a: 0.5 for a in ("theta1", "psi1", "theta2", "psi2")},
        "measurement_share": {a: 0.0576 for a in ("theta1", "psi1", "theta2", "psi2")},
        "method": "closed-loop twin (fake)", "twin_duration_s": 1.0, "n_frames": 25,
    }
    (out / "error_budget.json").write_text(json.dumps(budget))
