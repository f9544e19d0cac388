"""Synthetic inputs with a known truth for the alignment and fit tests (no rendering).

A session.toml with one calibrated camera, a pivot marker and two deck markers; a wave-like
platform log on its own clock; tracks made by projecting the platform-fixed markers
through the same CameraCalibration with pixel noise.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from calibration.io import CameraCalibration, save_calibration
from pipeline.model.geometry import ship_to_world
from pipeline.session import load_session

FRAME_S = 0.03
A_S = np.array([1.18, 0.0, 2.21])
DECK = {"deck_1": np.array([0.0, 0.6, 0.05]), "deck_2": np.array([0.8, -0.6, 0.05])}


def camera(name: str = "cam0", centre=(3.0, -3.0, 2.0), target=(0.8, 0.0, 1.4)) -> CameraCalibration:
    """A 1280x1024 camera at ``centre`` (m, world) looking at ``target``."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: camera axes in W (y down)
    K = np.array([[1400.0, 0, 640], [0, 1400.0, 512], [0, 0, 1]])
    return CameraCalibration(name, (1280, 1024), K, np.array([0.02, -0.01, 0, 0, 0]),
                             cv2.Rodrigues(R)[0].ravel(), -R @ centre, 0.2)


PAYLOAD_MARKER = """[[marker]]
name = "payload"
role = "payload"
bgr = [200, 60, 40]
radius_m = 0.04
"""


def write_session(folder: Path, extra_toml: str = "", double: bool = True) -> object:
    """session.toml + calib/cam0.json in ``folder``; returns the loaded Session."""
    folder.mkdir(parents=True, exist_ok=True)
    save_calibration(camera(), folder / "calib" / "cam0.json")
    payload = "payload_mass_kg = 20.0\nlink_cable_m = 0.5\n" if double else ""
    text = textwrap.dedent(f"""\
        [session]
        name = "synthetic"
        frame_interval_s = {FRAME_S}
        [rig]
        hook_mass_kg = 20.0
        main_cable_m = 1.0
        suspension_point_m = [{A_S[0]}, {A_S[1]}, {A_S[2]}]
        """) + payload + textwrap.dedent("""\
        [rig.pulleys_m]
        C = [1.67, 0.0, 2.30]
        J = [0.84, -0.78, 2.15]
        Q = [0.84, 0.78, 2.15]
        [platform]
        log = "platform.csv"
        [[camera]]
        name = "cam0"
        source = "cam0"
        calibration = "calib/cam0.json"
        [[marker]]
        name = "hook"
        role = "hook"
        bgr = [40, 40, 200]
        radius_m = 0.05
        [[marker]]
        name = "boom_tip"
        role = "pivot"
        bgr = [40, 200, 220]
        radius_m = 0.03
        [[marker]]
        name = "deck_1"
        role = "platform"
        appearance = "bright"
        position_m = [0.0, 0.6, 0.05]
        radius_m = 0.02
        [[marker]]
        name = "deck_2"
        role = "platform"
        appearance = "bright"
        position_m = [0.8, -0.6, 0.05]
        radius_m = 0.02
        """) + (PAYLOAD_MARKER if double else "") + textwrap.dedent(extra_toml)
    (folder / "session.toml").write_text(text)
    return load_session(folder)


def wave_pose(t_platform, seed: int = 1, roll_rms_deg: float = 4.0, pitch_rms_deg: float = 1.5):
    """Irregular sea-like roll and pitch (deg), (N,) each, at platform times (N,).

    A sum of six sinusoids with periods 2-12 s and random phases: aperiodic within a
    record, so the correlation has one clear peak.
    """
    rng = np.random.default_rng(seed)
    t = np.asarray(t_platform, float)
    out = []
    for rms in (roll_rms_deg, pitch_rms_deg):
        periods, phases = rng.uniform(2.0, 12.0, 6), rng.uniform(0, 2 * np.pi, 6)
        s = np.sum(np.sin(2 * np.pi * t[:, None] / periods + phases), axis=1)
        out.append(rms * s / np.sqrt(3.0))
    return out[0], out[1]


def platform_log_frame(t0: float, t1: float, rate_hz: float = 200.0, noise_deg: float = 0.01, seed: int = 1,
                       amplitude: float = 1.0, pose=wave_pose) -> pd.DataFrame:
    """A platform.csv table on the platform clock from t0 to t1, jittered samples, extra column."""
    rng = np.random.default_rng(seed + 100)
    t = np.arange(t0, t1, 1.0 / rate_hz)
    t = np.sort(t + rng.uniform(-0.2, 0.2, t.size) / rate_hz)
    roll, pitch = pose(t)  # the same sea as platform_tracks; seed only draws the noise
    return pd.DataFrame({
        "t_s": t, "roll_deg": amplitude * roll + rng.normal(0, noise_deg, t.size),
        "pitch_deg": amplitude * pitch + rng.normal(0, noise_deg, t.size),
        "yaw_deg": np.zeros(t.size), "heave_m": np.zeros(t.size), "status_word": np.arange(t.size) % 7,
    })


def platform_tracks(t_cam, offset_s: float, drift_ppm: float, noise_px: float = 0.3, seed: int = 2,
                    amplitude: float = 1.0, cal: CameraCalibration | None = None, pose=wave_pose) -> pd.DataFrame:
    """tracks.csv rows of the pivot and deck markers seen by cam0 at camera times t_cam (N,)."""
    cal = cal or camera()
    rng = np.random.default_rng(seed)
    tp = offset_s + (1 + drift_ppm * 1e-6) * np.asarray(t_cam, float)
    roll, pitch = (np.radians(amplitude * a) for a in pose(tp))
    rows = []
    for name, p_S in {"boom_tip": A_S, **DECK}.items():
        uv = cal.project(ship_to_world(p_S, roll, pitch)) + rng.normal(0, noise_px, (tp.size, 2))
        rows.append(pd.DataFrame({"frame": np.arange(tp.size), "t_s": t_cam, "camera": cal.camera, "marker": name,
                                  "u_px": uv[:, 0], "v_px": uv[:, 1], "quality": 1.0, "status": "ok"}))
    return pd.concat(rows, ignore_index=True)


ANTISWING_TOML = """
[antiswing]
enabled = true
k_l = {k_l}
pretension_n = 5.0
[rig.damping]
theta1_n_m_s = {c1}
psi1_n_m_s = {p1}
theta2_n_m_s = {c2}
psi2_n_m_s = {c2}
[simulation.excitation]
sea_state = 5
"""


def measured_angles(params, motion, q0_deg, qd0_deg_s, t, noise_deg: float = 0.05, seed: int = 3) -> pd.DataFrame:
    """aligned.csv-like table: the model's angles at t (N,) plus Gaussian noise, std columns, status."""
    from pipeline.model import simulate

    sim = simulate(params, motion, np.radians(q0_deg), np.radians(qd0_deg_s), t, with_forces=False)
    rng = np.random.default_rng(seed)
    y = np.degrees(sim.q) + rng.normal(0, noise_deg, sim.q.shape)
    names = ("theta1", "psi1", "theta2", "psi2")
    frame = pd.DataFrame({"t_s": t, **{f"{a}_deg": y[:, i] for i, a in enumerate(names)}})
    for a in names:
        frame[f"{a}_std_deg"] = noise_deg
    frame["status"] = "measured"
    frame["roll_deg"], frame["pitch_deg"] = 0.0, 0.0
    return frame
