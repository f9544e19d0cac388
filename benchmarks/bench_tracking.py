"""Decode-only vs decode + track on the same two-camera 960x720 PNG session, in one run.

    /work/venv/bin/python benchmarks/bench_tracking.py [--frames 300] [--keep DIR]

Writes a synthetic session (two cameras, hook and payload markers of the same colour,
cables, noise), then times (1) reading every frame through pipeline.frames and
(2) pipeline.track.track_session, and prints frames per second and the ratio.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.io import CameraCalibration, save_calibration  # noqa: E402
from pipeline.frames import open_frames  # noqa: E402
from pipeline.model.geometry import rig_points  # noqa: E402
from pipeline.session import load_session  # noqa: E402
from pipeline.track import track_session  # noqa: E402

log = logging.getLogger("bench_tracking")
SIZE = (960, 720)
A_W = np.array([0.0, 0.0, 2.0])
TOML = """
[session]
name = "bench"
frame_interval_s = 0.02
[rig]
hook_mass_kg = 1.0
payload_mass_kg = 1.0
main_cable_m = 1.0
link_cable_m = 0.5
suspension_point_m = [0.0, 0.0, 2.0]
{cameras}
[[marker]]
name = "hook"
role = "hook"
bgr = [40, 40, 200]
radius_m = 0.05
[[marker]]
name = "payload"
role = "payload"
bgr = [40, 40, 200]
radius_m = 0.05
"""


def _camera(name: str, yaw_deg: float) -> CameraCalibration:
    """Camera 3 m from the rig, looking at (0, 0, 1.2), turned by yaw about z."""
    a = np.radians(yaw_deg)
    centre = np.array([3.0 * np.sin(a), -3.0 * np.cos(a), 1.2])
    forward = -centre * np.array([1, 1, 0]) / np.linalg.norm(centre[:2])
    right = np.cross(forward, [0, 0, 1.0])
    R = np.stack([right, np.cross(forward, right), forward])
    K = np.array([[800.0, 0, 479.5], [0, 800.0, 359.5], [0, 0, 1]])
    return CameraCalibration(name, SIZE, K, np.zeros(5), cv2.Rodrigues(R)[0].ravel(), -R @ centre, 0.1)


def write_session(folder: Path, n: int) -> None:
    cams = {"cam0": _camera("cam0", 0.0), "cam1": _camera("cam1", 70.0)}
    rng = np.random.default_rng(0)
    t = np.arange(n) * 0.02
    th = np.radians(20) * np.sin(2 * np.pi * t / 2.0)
    M, K = rig_points(A_W, np.stack([th, 0.5 * th, 1.3 * th, 0.4 * th], -1), 1.0, 0.5)
    yy, xx = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    background = np.dstack([90 + 40 * xx / SIZE[0] + 20 * yy / SIZE[1]] * 3).astype(np.float32)
    blocks = []
    for name, cal in cams.items():
        save_calibration(cal, folder / "calib" / f"{name}.json")
        (folder / name).mkdir(parents=True)
        for k in range(n):
            img = background + rng.normal(0, 3, background.shape).astype(np.float32)
            (a, m, p) = cal.project(np.array([A_W, M[k], K[k]]))
            for q0, q1 in ((a, m), (m, p)):
                cv2.line(img, (int(q0[0] * 16), int(q0[1] * 16)), (int(q1[0] * 16), int(q1[1] * 16)),
                         (50, 50, 50), 2, cv2.LINE_AA, shift=4)
            for c in (m, p):
                cv2.circle(img, (int(c[0] * 16), int(c[1] * 16)), int(800 * 0.05 / 3 * 16), (40, 40, 200),
                           -1, cv2.LINE_AA, shift=4)
            cv2.imwrite(str(folder / name / f"frame_{k:06d}.png"), np.clip(img, 0, 255).astype(np.uint8))
        blocks.append(f'[[camera]]\nname = "{name}"\nsource = "{name}"\ncalibration = "calib/{name}.json"\n')
    (folder / "session.toml").write_text(TOML.format(cameras="\n".join(blocks)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--keep", type=Path, help="write the session here and keep it")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_tracking_"))
    try:
        if not (folder / "session.toml").exists():
            write_session(folder, args.frames)
        session = load_session(folder)
        n = 0
        t0 = time.perf_counter()
        for cam in session.cameras:
            n += sum(f.image is not None for f in open_frames(cam, session.frame_interval_s))
        decode = time.perf_counter() - t0
        from calibration import calibrate_camera
        cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
        t0 = time.perf_counter()
        tracks = track_session(session, cals)
        track = time.perf_counter() - t0
        ok = (tracks.status == "ok").mean()
        per_cam = n / len(session.cameras)
        log.info("frames: %d per camera x %d cameras, %d x %d", per_cam, len(session.cameras), *SIZE)
        log.info("decode only:    %.2f s  (%.0f frames/s per camera)", decode, per_cam / decode)
        log.info("decode + track: %.2f s  (%.0f frames/s per camera), ratio %.2f, ok %.1f %%",
                 track, per_cam / track, track / decode, 100 * ok)
    finally:
        if args.keep is None:
            shutil.rmtree(folder)


if __name__ == "__main__":
    main()
