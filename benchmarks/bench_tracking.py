"""Decode-only vs decode + track + reconstruct on the same two-camera 960x720 PNG session, in one run.

    /work/venv/bin/python benchmarks/bench_tracking.py [--frames 300] [--video] [--noise 3] [--repeats 3]
        [--keep DIR]

Writes a synthetic session (two cameras, hook and payload markers of the same colour,
cables, Gaussian noise of --noise grey levels per channel; PNG frames, or mp4v videos with
--video), then times on the same frames (1) reading every frame through pipeline.frames,
the cameras one after the other, concurrently with two decode threads each, and concurrently
as the tracker reads them (pipeline.track.decode_workers: on two cores, each camera's thread
decodes its own frames, the fastest way to decode here), and for PNG also with plain cv2.imread (the reader before pipeline.png_decode),
(2) pipeline.track.track_session (cameras concurrent), and (3)
pipeline.reconstruct.reconstruct on the resulting tracks with the session's calibrations;
prints wall and CPU time, frames per second per camera and the ratio of (2) + (3) to the
decode as the tracker reads. That decode, (2) and (3) are run as --repeats back-to-back
pairs (this machine's speed drifts by up to 30 % between minutes, so a decode timed minutes
apart from the pipeline moves the ratio by +-0.15); the median ratio is reported. The
tracker's and the filter's numba kernels are loaded from their cache
before (a warm-up on the first 40 frames, timed and printed apart, as the decoder's are loaded
by the first decode run). Also logs /proc/loadavg before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.io import CameraCalibration, save_calibration  # noqa: E402
from pipeline.frames import open_frames  # noqa: E402
from pipeline.model.geometry import rig_points  # noqa: E402
from pipeline.session import load_session  # noqa: E402
from pipeline.reconstruct import reconstruct  # noqa: E402
from pipeline.track import COLUMNS, CameraTracker, decode_workers, track_session  # noqa: E402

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


def write_session(folder: Path, n: int, video: bool = False, noise: float = 3.0) -> None:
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
        writer = None
        if video:
            writer = cv2.VideoWriter(str(folder / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 50.0, SIZE)
        else:
            (folder / name).mkdir(parents=True)
        for k in range(n):
            img = background + rng.normal(0, noise, background.shape).astype(np.float32)
            (a, m, p) = cal.project(np.array([A_W, M[k], K[k]]))
            for q0, q1 in ((a, m), (m, p)):
                cv2.line(img, (int(q0[0] * 16), int(q0[1] * 16)), (int(q1[0] * 16), int(q1[1] * 16)),
                         (50, 50, 50), 2, cv2.LINE_AA, shift=4)
            for c in (m, p):
                cv2.circle(img, (int(c[0] * 16), int(c[1] * 16)), int(800 * 0.05 / 3 * 16), (40, 40, 200),
                           -1, cv2.LINE_AA, shift=4)
            img = np.clip(img, 0, 255).astype(np.uint8)
            if writer is not None:
                writer.write(img)
            else:
                cv2.imwrite(str(folder / name / f"frame_{k:06d}.png"), img)
        if writer is not None:
            writer.release()
        source = f"{name}.mp4" if video else name
        blocks.append(f'[[camera]]\nname = "{name}"\nsource = "{source}"\ncalibration = "calib/{name}.json"\n')
    (folder / "session.toml").write_text(TOML.format(cameras="\n".join(blocks)))


def _decode(camera, interval_s: float, workers: int = 2) -> int:
    """Frames read (images not None) from one camera, with `workers` PNG decode threads (0: in this thread)."""
    return sum(f.image is not None for f in open_frames(camera, interval_s, workers=workers))


def _decode_opencv(camera) -> int:
    """Frames read by plain cv2.imread, one after the other (the reader before pipeline.png_decode)."""
    return sum(cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None for p in sorted(camera.source.glob("*.png")))


def _warm_up(session, cals) -> None:
    """Track the first frames of each camera and reconstruct them: loads every kernel once."""
    trackers = {c.name: CameraTracker(session, cals[c.name]) for c in session.cameras}
    rows = []
    for camera in session.cameras:
        for _, frame in zip(range(40), open_frames(camera, session.frame_interval_s)):
            rows.extend(trackers[camera.name].process(frame))
    reconstruct(session, pd.DataFrame(rows, columns=COLUMNS), cals, None,
                {"method": "none", "offset_s": None, "drift_ppm": None})


def _timed(fn):
    """(result, wall s, process CPU s) of fn()."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


@dataclasses.dataclass
class PairRun:
    """One repeat: the concurrent decode, then decode + track and reconstruct, right after it (s)."""
    decode: float
    decode_cpu: float
    track: float
    track_cpu: float
    rec: float
    rec_cpu: float
    tracks: pd.DataFrame


def _run_pair(pool: ThreadPoolExecutor, session, cals) -> PairRun:
    """Decode alone, then the pipeline, back to back: the machine's speed, which drifts by up to 30 %
    between minutes here, is then nearly the same for both sides of the ratio."""
    dt, cams = session.frame_interval_s, session.cameras
    workers = decode_workers(len(cams))
    _, dec, dec_cpu = _timed(lambda: sum(pool.map(lambda c: _decode(c, dt, workers), cams)))
    tracks, track, track_cpu = _timed(lambda: track_session(session, cals))
    _, rec, rec_cpu = _timed(lambda: reconstruct(session, tracks, cals, None,
                                                 {"method": "none", "offset_s": None, "drift_ppm": None}))
    return PairRun(dec, dec_cpu, track, track_cpu, rec, rec_cpu, tracks)


def _loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "n/a"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--video", action="store_true", help="mp4v videos instead of PNG frames")
    parser.add_argument("--noise", type=float, default=3.0, help="sensor noise, grey levels per channel (PNG size and "
                        "decode time grow with it)")
    parser.add_argument("--repeats", type=int, default=3, help="decode / pipeline pairs, run back to back; the "
                        "median ratio is reported")
    parser.add_argument("--keep", type=Path, help="write the session here and keep it")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_tracking_"))
    try:
        if not (folder / "session.toml").exists():
            write_session(folder, args.frames, args.video, args.noise)
        session = load_session(folder)
        from calibration import calibrate_camera
        cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
        dt, cams = session.frame_interval_s, session.cameras
        log.info("load before: %s", _loadavg())
        n, seq, seq_cpu = _timed(lambda: sum(_decode(c, dt) for c in cams))
        with ThreadPoolExecutor(len(cams)) as pool:
            two = _timed(lambda: sum(pool.map(lambda c: _decode(c, dt, 2), cams)))[1:]
            opencv = None if args.video else _timed(lambda: sum(pool.map(_decode_opencv, cams)))[1:]
            # one-time loading of the tracker's and the filter's numba kernels from their cache (the
            # decoder's were loaded by the first decode run): paid once per process, timed apart
            _, warm, _ = _timed(lambda: _warm_up(session, cals))
            runs = [_run_pair(pool, session, cals) for _ in range(args.repeats)]
        log.info("kernel loading before the timed runs (once per process): %.2f s", warm)
        log.info("load after:  %s", _loadavg())
        per_cam = n / len(cams)
        ok = (runs[-1].tracks.status == "ok").mean()
        log.info("frames: %d per camera x %d cameras, %d x %d; ok %.1f %%", per_cam, len(cams), *SIZE, 100 * ok)
        rows = [("decode, cameras in turn", seq, seq_cpu), ("decode, concurrent, 2 threads each", *two)]
        rows += [("cv2.imread, cameras concurrent", *opencv)] if opencv else []
        for k, run in enumerate(runs):
            rows += [(f"[{k}] decode, as the tracker does", run.decode, run.decode_cpu),
                     (f"[{k}] decode + track (concurrent)", run.track, run.track_cpu),
                     (f"[{k}] reconstruct", run.rec, run.rec_cpu),
                     (f"[{k}] decode + track + reconstruct", run.track + run.rec, run.track_cpu + run.rec_cpu)]
        for label, wall, cpu in rows:
            log.info("%-34s %6.2f s wall (%4.0f frames/s per camera), %6.2f s CPU (%.1f ms per camera frame)",
                     label, wall, per_cam / wall, cpu, 1e3 * cpu / n)
        ratios = [(r.track + r.rec) / r.decode for r in runs]
        median = runs[int(np.argsort(ratios)[len(runs) // 2])]
        versus_opencv = f" (/ cv2.imread: {(median.track + median.rec) / opencv[0]:.2f})" if opencv else ""
        log.info("ratio (decode + track + reconstruct) / concurrent decode, per repeat: %s; median %.2f%s; "
                 "CPU use %.2f cores", " ".join(f"{r:.2f}" for r in ratios), float(np.median(ratios)),
                 versus_opencv, median.track_cpu / median.track)
        log.info("frames/s per camera, decode + track + reconstruct: %s",
                 " ".join(f"{per_cam / (r.track + r.rec):.0f}" for r in runs))
    finally:
        if args.keep is None:
            shutil.rmtree(folder)


if __name__ == "__main__":
    main()
