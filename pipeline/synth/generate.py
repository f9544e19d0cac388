"""`python -m pipeline synth SCENARIO OUT`: a whole synthetic session with its truth.

Random streams are keyed by (seed, purpose, camera, frame) so every frame's noise is
fixed by the seed alone, whatever the order of rendering: the same seed gives the same
bytes. The session is assembled in a temporary folder beside OUT and renamed at the end.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration, save_calibration
from pipeline.errors import DataError, SessionError
from pipeline.io_utils import write_csv_atomic, write_json_atomic, write_text_atomic
from pipeline.model import PlatformMotion, params_from_session, simulate, sinusoidal_motion, still_motion
from pipeline.progress import progress
from pipeline.session import ANGLES, Session, load_session
from pipeline.synth import toml_out
from pipeline.synth.board import board_visible, calibration_poses, render_board, world_board_pose
from pipeline.synth.camera import look_at_calibration
from pipeline.synth.render import CameraView, render_frame
from pipeline.synth.rig import Trajectory, exposure_times, lookup_trajectory, rig_scene, rig_states
from pipeline.synth.scenario import Scenario, SynthCamera, load_scenario
from pipeline.synth.writer import FrameSink, frame_schedule, write_image, write_platform_log, write_timestamps

log = logging.getLogger(__name__)

# purposes of the random streams
_BACKGROUND, _FRAME, _SCHEDULE, _BOARD, _PLATFORM = range(5)
WORLD_BOARD_SUPERSAMPLE = 16  # the one image that fixes the pose: its edges sampled finer (synth.board.render_board)


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng([seed, *key])


def true_calibration(cam: SynthCamera) -> CameraCalibration:
    """The camera's true calibration (the contract's JSON form) from the scenario."""
    return look_at_calibration(cam.name, cam.image_size, cam.focal_px, cam.principal_px, cam.dist,
                               cam.position_m, cam.look_at_m, cam.up)


def scenario_motion(session: Session) -> PlatformMotion:
    exc = session.simulation.excitation
    return still_motion() if exc.is_zero else sinusoidal_motion(exc)


def simulate_truth(session: Session, motion: PlatformMotion, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's q (N, 4) rad at the distinct non-negative times t (N,) covering ``times``;
    the rig is released at t = 0 from [simulation] initial_deg / initial_rate_deg_s."""
    t = np.unique(np.concatenate([[0.0], np.maximum(np.asarray(times, float), 0.0)]))
    sim = session.simulation
    result = simulate(params_from_session(session), motion, np.radians(sim.initial_deg),
                      np.radians(sim.initial_rate_deg_s), t, with_forces=False)
    return t, result.q


def _write_calibration_images(root: Path, sc: Scenario, index: int, view: CameraView) -> None:
    """calib/<cam>/board_NN.<fmt> at varied poses and calib/<cam>_world.<fmt> at the world pose."""
    cam, board = sc.cameras[index], sc.session.board
    rng = _rng(sc.seed, _BOARD, index)
    for n, (rvec, tvec) in enumerate(calibration_poses(view, board, sc.board_poses, rng)):
        write_image(root / "calib" / cam.name / f"board_{n:02d}.{sc.calib_format}",
                    render_board(view, board, rvec, tvec, cam.imaging, rng))
    wb = sc.world_board
    rvec, tvec = world_board_pose(view, wb.origin_m, wb.x_axis, wb.y_axis)
    if not board_visible(view, board, rvec, tvec):
        raise SessionError(f"{sc.path}: key 'synth.world_board': the board is not wholly in view of camera '{cam.name}'")
    image = render_board(view, board, rvec, tvec, cam.imaging, rng, supersample=WORLD_BOARD_SUPERSAMPLE)
    write_image(root / "calib" / f"{cam.name}_world.{sc.calib_format}", image)


def _occluded(sc: Scenario, cam: SynthCamera, t: float) -> tuple[int, ...]:
    names = [m.name for m in sc.session.markers]
    return tuple(names.index(o.marker) for o in sc.occlusions if o.camera == cam.name and o.start_s <= t <= o.end_s)


def _write_camera(root: Path, sc: Scenario, index: int, view: CameraView, motion: PlatformMotion,
                  trajectory: Trajectory, schedule) -> None:
    cam, session = sc.cameras[index], sc.session
    scene = rig_scene(session)
    counters, times = schedule
    target = root / (cam.name if cam.format == "png" else f"{cam.name}.{cam.format}")
    sink = FrameSink(target, cam.format, 1.0 / session.frame_interval_s, cam.image_size, cam.gray)
    try:
        for k, t in progress(zip(counters, times), total=len(counters), desc=cam.name, unit="frame"):
            sub = exposure_times(t, cam.imaging.exposure_s, cam.imaging.substeps)
            states = rig_states(session, motion, trajectory, sub)
            sink.write(int(k), render_frame(scene, view, states, cam.imaging, _rng(sc.seed, _FRAME, index, int(k)),
                                            _occluded(sc, cam, t)))
    finally:
        sink.close()
    if cam.needs_timestamps:
        ts = target / "timestamps.csv" if cam.format == "png" else root / f"{cam.name}_timestamps.csv"
        write_timestamps(ts, counters, times)


def _schedules(sc: Scenario, n_frames: int) -> list:
    dt = sc.session.frame_interval_s
    return [frame_schedule(n_frames, dt, c.phase_s, c.timestamp_jitter_s, c.drop_probability, _rng(sc.seed, _SCHEDULE, i))
            for i, c in enumerate(sc.cameras)]


def _truth(root: Path, sc: Scenario, t_nominal: np.ndarray, q: np.ndarray, cals: list) -> None:
    truth = pd.DataFrame({"t_s": t_nominal, **{f"{a}_deg": np.degrees(q[:, i]) for i, a in enumerate(ANGLES)}})
    write_csv_atomic(root / "truth" / "truth.csv", truth)
    for cal in cals:
        save_calibration(cal, root / "truth" / f"{cal.camera}.json")
    spec = sc.platform_log
    write_json_atomic(root / "truth" / "truth.json", {
        "offset_s": spec.offset_s if spec else None, "drift_ppm": spec.drift_ppm if spec else None,
        "model": {k: v for k, v in vars(params_from_session(sc.session)).items()},
        "cameras": {cal.camera: cal.to_json() for cal in cals},
        "scenario": sc.raw, "seed": sc.seed,
    })


def build_session(sc: Scenario, root: Path) -> None:
    """Everything of the session into the (empty) folder ``root``."""
    session, dt = sc.session, sc.session.frame_interval_s
    n_frames = int(round(sc.duration_s / dt)) + 1
    t_nominal = np.arange(n_frames) * dt
    schedules = _schedules(sc, n_frames)
    cals = [true_calibration(c) for c in sc.cameras]
    views = [CameraView.build(cal, c.imaging, [sc.seed, _BACKGROUND, i], c.gray) for i, (cal, c) in enumerate(zip(cals, sc.cameras))]
    for i, view in enumerate(views):
        _write_calibration_images(root, sc, i, view)
    sub_times = [exposure_times(t, c.imaging.exposure_s, c.imaging.substeps)
                 for c, (_, times) in zip(sc.cameras, schedules) for t in times]
    motion = scenario_motion(session)
    log.info("simulating %.1f s of the rig", sc.duration_s)
    t_sim, q_sim = simulate_truth(session, motion, np.concatenate([t_nominal, *sub_times]))
    trajectory = lookup_trajectory(t_sim, q_sim)
    for i, view in enumerate(views):
        _write_camera(root, sc, i, view, motion, trajectory, schedules[i])
    if sc.platform_log is not None:
        write_platform_log(root / "platform.csv", motion, sc.platform_log, t_nominal[-1] + dt, _rng(sc.seed, _PLATFORM))
    _truth(root, sc, t_nominal, trajectory(t_nominal), cals)
    header = f"Synthetic session written by `python -m pipeline synth {sc.path.name}` (seed {sc.seed}).\nTruth: truth/ (never read by the pipeline)."
    write_text_atomic(root / "session.toml", toml_out.dumps(sc.session_raw, header))


def publish_folder(out_dir: Path, build) -> Path:
    """Run ``build(tmp)`` into a fresh folder beside out_dir, then rename it onto out_dir
    (replacing an earlier synthetic session there, never anything else)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not (out_dir / "truth" / "truth.json").exists():
        raise DataError(f"{out_dir}: exists and is not a synthetic session; refusing to replace it")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        build(tmp)
        load_session(tmp)  # the written session must satisfy the contract
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old")
            os.replace(out_dir, old)
            shutil.rmtree(old)
        os.replace(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    log.info("wrote %s", out_dir)
    return out_dir


def synthesize(scenario_path: str | Path, out_dir: str | Path) -> Path:
    """Write the session folder of the scenario to out_dir and return out_dir."""
    sc = load_scenario(scenario_path)
    return publish_folder(Path(out_dir), lambda root: build_session(sc, root))
