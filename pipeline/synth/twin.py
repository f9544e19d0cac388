"""The closed-loop twin: a given trajectory q(t) rendered through a session's calibrated
cameras, so the pipeline's image-acquisition error can be measured on a known truth."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration, save_calibration
from pipeline.io_utils import write_csv_atomic, write_json_atomic, write_text_atomic
from pipeline.model import PlatformMotion
from pipeline.session import ANGLES, Session
from pipeline.synth import toml_out
from pipeline.synth.generate import publish_folder
from pipeline.synth.render import CameraView, Imaging, render_frame
from pipeline.synth.rig import exposure_times, rig_scene, rig_states, trajectory_from_samples
from pipeline.synth.writer import FrameSink, write_timestamps


def render_twin_frames(session: Session, calibrations: dict[str, CameraCalibration], t: np.ndarray, q: np.ndarray,
                       motion: PlatformMotion, imaging: Imaging = Imaging(), seed: int = 0, gray=()):
    """Yield (camera name, frame index, image) for every camera of ``session`` that has a
    calibration, at the frame times t (N,) of the trajectory q (N, 4) rad (spline between)."""
    trajectory = trajectory_from_samples(t, q)
    scene = rig_scene(session)
    for i, cam in enumerate(c for c in session.cameras if c.name in calibrations):
        view = CameraView.build(calibrations[cam.name], imaging, [seed, 0, i], cam.name in gray)
        exposure = cam.exposure_s if cam.exposure_s is not None else imaging.exposure_s
        for k, tk in enumerate(t):
            states = rig_states(session, motion, trajectory, exposure_times(tk, exposure, imaging.substeps))
            yield cam.name, k, render_frame(scene, view, states, imaging, np.random.default_rng([seed, 1, i, k]))


def render_twin(session: Session, calibrations: dict[str, CameraCalibration], t: np.ndarray, q: np.ndarray,
                motion: PlatformMotion, imaging: Imaging = Imaging(), out_dir: Path | None = None, seed: int = 0,
                gray=()):
    """Render the twin into a session folder out_dir (returned) or, without out_dir, into
    memory: {camera: (N, H, W[, 3]) uint8}. The folder's session.toml is the session's own
    with cameras pointing at the rendered frames and the given calibrations; truth/truth.csv
    holds q at t, and the platform log is copied."""
    frames = render_twin_frames(session, calibrations, t, q, motion, imaging, seed, gray)
    if out_dir is None:
        out: dict[str, list] = {}
        for name, _, img in frames:
            out.setdefault(name, []).append(img)
        return {name: np.stack(images) for name, images in out.items()}

    def build(root: Path) -> None:
        sinks = {}
        for name, k, img in frames:
            if name not in sinks:
                sinks[name] = FrameSink(root / name, "png", 1.0, img.shape[1::-1], img.ndim == 2)
            sinks[name].write(k, img)
        raw = {key: value for key, value in session.raw.items() if key != "camera"}
        raw["camera"] = []
        for name in sinks:
            write_timestamps(root / name / "timestamps.csv", np.arange(len(t)), np.asarray(t, float))
            save_calibration(calibrations[name], root / "calib" / f"{name}.json")
            raw["camera"].append({"name": name, "source": name, "calibration": f"calib/{name}.json"})
        if session.platform.log is not None and session.platform.log.exists():
            shutil.copy(session.platform.log, root / "platform.csv")
            raw["platform"] = {**raw.get("platform", {}), "log": "platform.csv"}
        write_csv_atomic(root / "truth" / "truth.csv", pd.DataFrame(
            {"t_s": t, **{f"{a}_deg": np.degrees(np.asarray(q)[:, j]) for j, a in enumerate(ANGLES)}}))
        write_json_atomic(root / "truth" / "truth.json", {"twin_of": str(session.path), "seed": seed})
        write_text_atomic(root / "session.toml", toml_out.dumps(raw, f"Closed-loop twin of {session.path}"))

    return publish_folder(Path(out_dir), build)
