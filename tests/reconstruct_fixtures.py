"""Synthetic tracks for the reconstruction tests and benchmark (no renderer needed).

A smooth truth (sums of sinusoids, 0.5-1.2 Hz, ~10 deg), marker centres from
geometry.rig_points, pixels from CameraCalibration.project of the sphere's apparent centre,
plus Gaussian pixel noise, outliers, dropped frames, gaps, and per-camera clock offsets.
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from calibration.io import CameraCalibration
from pipeline.model.geometry import rig_points, ship_to_world
from pipeline.session import Session, load_session
from pipeline.ukf_model import sphere_image_centre

A_S = np.array([1.18, 0.0, 2.21])
LOOK_AT = np.array([1.18, 0.0, 1.3])
FRONT = np.array([1.18 + 3.5, 0.3, 1.5])  # looks back along -x: sees y and z
SIDE = np.array([1.0, -3.6, 1.4])  # looks along +y: sees x and z
OBLIQUE = np.array([1.18 + 2.4, -2.4, 3.6])  # 45 deg between the two, looking down ~35 deg
LEVEL = np.array([1.18, -3.5, 1.89])  # along +y, 11 deg above the hook at rest: psi is nearly depth
HOOK_REST = np.array([1.18, 0.0, 1.21])


def session_toml(double: bool = True, pivot: bool = False, cameras=("cam0", "cam1"), dt: float = 0.03) -> str:
    rig = "link_cable_m = 0.5\npayload_mass_kg = 20.0\n" if double else ""
    text = f"""
[session]
name = "synthetic"
frame_interval_s = {dt}
[rig]
hook_mass_kg = 20.0
main_cable_m = 1.0
{rig}suspension_point_m = [{A_S[0]}, {A_S[1]}, {A_S[2]}]
[[marker]]
name = "hook"
role = "hook"
bgr = [40, 40, 200]
radius_m = 0.05
"""
    if double:
        text += '[[marker]]\nname = "load"\nrole = "payload"\nbgr = [200, 60, 40]\nradius_m = 0.06\n'
    if pivot:
        text += '[[marker]]\nname = "tip"\nrole = "pivot"\nbgr = [40, 200, 220]\nradius_m = 0.03\n'
    for c in cameras:
        text += f'[[camera]]\nname = "{c}"\nsource = "{c}"\ncalibration = "calib/{c}.json"\n'
    return text


def make_session(folder: Path, **kwargs) -> Session:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "session.toml").write_text(session_toml(**kwargs))
    return load_session(folder)


def look_at_camera(name: str, position, target=LOOK_AT, f: float = 1000.0, size=(960, 720),
                   dist=(-0.08, 0.03, 0.0005, -0.0003, 0.0)) -> CameraCalibration:
    """A camera at ``position`` (3,) looking at ``target``; OpenCV axes (x right, y down, z forward)."""
    z = np.asarray(target, float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[f, 0, size[0] / 2 - 0.5], [0, f, size[1] / 2 - 0.5], [0, 0, 1.0]])
    return CameraCalibration(name, size, K, np.array(dist, float), cv2.Rodrigues(R)[0].ravel(),
                             -R @ np.asarray(position, float))


def with_stated_uncertainty(cal: CameraCalibration, pose_std=(np.radians(0.1), 0.005), focal_rel: float = 1e-3,
                            centre_px: float = 0.5) -> CameraCalibration:
    """The calibration with an uncertainty stated in its quality report (as a file may carry it):
    pose_std (rad per rvec axis, m per tvec axis), focal std focal_rel * f, centre std centre_px."""
    f = cal.K[0, 0], cal.K[1, 1]
    std = {"fx": focal_rel * f[0], "fy": focal_rel * f[1], "cx": centre_px, "cy": centre_px}
    pose = [pose_std[0]] * 3 + [pose_std[1]] * 3
    return dataclasses.replace(cal, extra={"quality": {"std": std, "pose_std": pose}})


def truth_angles(t: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N,) s -> (N, 4) rad: two-tone swings, 0.5-1.2 Hz, ~10 deg times scale."""
    w = 2 * np.pi * np.array([[0.55, 1.1], [0.62, 0.9], [0.7, 1.2], [0.5, 1.05]])
    amp = np.radians([[9.0, 3.0], [7.0, 2.0], [10.0, 4.0], [6.0, 3.0]])
    ph = np.array([[0.0, 1.0], [0.5, 2.0], [1.0, 0.3], [2.0, 1.5]])
    return scale * np.sum(amp[None] * np.sin(w[None] * t[:, None, None] + ph[None]), axis=2)


def rolling_pose(t: np.ndarray, fast: bool = False) -> np.ndarray:
    """(N,) s platform time -> (N, 2) roll, pitch (rad): 9 deg / 14.8 s and 2 deg / 6 s; fast: at the
    pendulums' own periods, 1.5 deg / 0.9 s and 1.2 deg / 1.3 s."""
    (a_roll, p_roll), (a_pitch, p_pitch) = ((1.5, 0.9), (1.2, 1.3)) if fast else ((9.0, 14.8), (2.0, 6.0))
    return np.column_stack([np.radians(a_roll) * np.sin(2 * np.pi * t / p_roll),
                            np.radians(a_pitch) * np.sin(2 * np.pi * t / p_pitch + 0.4)])


@dataclass
class SynthConfig:
    duration_s: float = 20.0
    dt: float = 0.03
    sigma_px: float = 0.3
    outlier_rate: float = 0.01  # fraction of marker rows displaced by 8-30 px
    drop_rate: float = 0.01  # fraction of camera frames dropped (no rows at all)
    gap_s: tuple | None = None  # (start, end): no camera sees anything
    cam_offsets_s: dict = field(default_factory=dict)  # camera -> clock offset of its frames
    platform_offset_s: float | None = None  # moving platform: t_platform = t_camera + offset
    fast_platform: bool = False  # the platform moves at the pendulums' periods (rolling_pose)
    swing_scale: float = 1.0  # the truth's amplitude over truth_angles' ~10 deg
    seed: int = 1


def suspension_truth(t: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """A(t) (N, 3) in W: fixed, or rolling with the platform."""
    if cfg.platform_offset_s is None:
        return np.tile(A_S, (len(t), 1))
    rp = rolling_pose(t + cfg.platform_offset_s, cfg.fast_platform)
    return ship_to_world(A_S, rp[:, 0], rp[:, 1]).reshape(-1, 3)


def synth_tracks(session: Session, cals: dict[str, CameraCalibration], cfg: SynthConfig):
    """-> (tracks DataFrame in the tracks.csv columns, truth (N, 4) rad on the grid, n_outliers)."""
    rng = np.random.default_rng(cfg.seed)
    k = np.arange(int(round(cfg.duration_s / cfg.dt)))
    double = session.rig.is_double
    markers = [m for m in session.markers if m.role in ("hook", "payload", "pivot")]
    frames, n_out = [], 0
    for cam, cal in cals.items():
        t = k * cfg.dt + cfg.cam_offsets_s.get(cam, 0.0)
        A = suspension_truth(t, cfg)
        M, K = rig_points(A, truth_angles(t, cfg.swing_scale), 1.0, 0.5 if double else None)
        keep = rng.random(len(k)) >= cfg.drop_rate
        if cfg.gap_s is not None:
            keep &= (t < cfg.gap_s[0]) | (t > cfg.gap_s[1])
        for m in markers:
            P = {"hook": M, "payload": K, "pivot": A}[m.role]
            uv = cal.project(sphere_image_centre(cal.R, cal.tvec, P, np.full(len(P), m.radius_m)))
            uv += rng.normal(0.0, cfg.sigma_px, uv.shape)
            out = rng.random(len(k)) < cfg.outlier_rate
            uv[out] += rng.choice([-1, 1], (out.sum(), 2)) * rng.uniform(8, 30, (out.sum(), 2))
            n_out += int((out & keep).sum())
            frames.append(pd.DataFrame({"frame": k[keep], "t_s": t[keep], "camera": cam, "marker": m.name,
                                        "u_px": uv[keep, 0], "v_px": uv[keep, 1], "quality": 1.0,
                                        "status": "ok"}))
    tracks = pd.concat(frames, ignore_index=True).sort_values(["frame", "camera"], kind="stable")
    return tracks.reset_index(drop=True), truth_angles(k * cfg.dt, cfg.swing_scale), n_out


def platform_log_frame(duration_s: float, offset_s: float, fast: bool = False, rate_hz: float = 100.0) -> pd.DataFrame:
    """A platform.csv (platform clock) covering the camera run mapped by ``offset_s``."""
    t = np.arange(offset_s - 1.0, offset_s + duration_s + 1.0, 1.0 / rate_hz)
    rp = np.degrees(rolling_pose(t, fast))
    return pd.DataFrame({"t_s": t, "roll_deg": rp[:, 0], "pitch_deg": rp[:, 1]})


def angle_errors(angles: pd.DataFrame, truth: np.ndarray) -> np.ndarray:
    """(N, 4) deg estimate - truth on the grid rows present in both."""
    return angles[[f"{a}_deg" for a in ("theta1", "psi1", "theta2", "psi2")]].to_numpy()[: len(truth)] \
        - np.degrees(truth)[: len(angles)]
