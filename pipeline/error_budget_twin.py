"""The closed-loop twin of a session: a known motion seen through the session's own cameras.

Two levels (docs/error-budget.md):
- image level: every frame re-rendered with the synthetic rig (pipeline.synth.render) through
  the calibrated cameras, at the session's frame times, image size and exposure, then tracked;
- track level: the markers' exact projections written straight into tracks.csv form, with
  each imaging effect (pixel noise, motion blur, timing jitter, dropped frames) on or off.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration
from pipeline.model.motion import PlatformMotion
from pipeline.session import Session
from pipeline.synth.render import Imaging
from pipeline.synth.rig import Trajectory, exposure_times, rig_states
from pipeline.synth.twin import render_twin_frames
from pipeline.synth.scenario import VIDEO_FORMATS
from pipeline.synth.writer import FrameSink, write_timestamps
from pipeline.progress import progress

log = logging.getLogger(__name__)

BLUR_SUBSTEPS = 9  # instants averaged over the exposure for the track-level blur


@dataclass
class Twin:
    """A known motion and where the session's cameras saw it.

    trajectory: camera times (n,) -> q (n, 4) rad (NaN columns for a single pendulum);
    frames: per camera, DataFrame(frame, t_s) of the frames the session really has (drops
    and jitter included); exposure_s and gray per camera.
    """

    session: Session
    calibrations: dict[str, CameraCalibration]
    motion: PlatformMotion
    trajectory: Trajectory
    frames: dict[str, pd.DataFrame]
    exposure_s: dict[str, float]
    gray: dict[str, bool]

    def marker_positions(self, t: np.ndarray) -> np.ndarray:
        """World centres (N, n_markers, 3) of the session's markers at times t (N,), NaN when absent."""
        return rig_states(self.session, self.motion, self.trajectory, t).centres


def render_twin(twin: Twin, out_dir: Path, imaging: Imaging, seed: int, *, blur: bool = True,
                nominal: bool = False) -> Session:
    """Render every camera's frames with pipeline.synth into out_dir, in the session's own format
    (a PNG folder, or a video file of the same container and codec) plus <camera>_timestamps.csv.

    Each camera separately, at its own frame counters and times (the synth twin renders one
    common timeline). imaging: the renderer's conditions; blur: expose over the camera's
    own exposure time (else an instant); nominal: the full counter grid at k * frame_interval_s
    (no drops, no jitter) instead of the session's recorded frames.
    Returns the session pointing at the twin's frames (rig, markers, calibrations the same).
    """
    cameras = []
    for i, cam in enumerate(twin.session.cameras):
        frames = nominal_frames(twin, cam.name) if nominal else twin.frames[cam.name]
        one = dataclasses.replace(twin.session, cameras=(dataclasses.replace(
            cam, exposure_s=twin.exposure_s[cam.name] if blur else 0.0),))
        counters, t = frames["frame"].to_numpy(), frames["t_s"].to_numpy(float)
        cal = twin.calibrations[cam.name]
        fmt = cam.source.suffix.lstrip(".").lower()
        fmt = fmt if fmt in VIDEO_FORMATS else "png"  # the session's own codec: its artefacts are imaging error too
        source = Path(out_dir) / (cam.name if fmt == "png" else f"{cam.name}.{fmt}")
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        sink = FrameSink(source, fmt, 1.0 / twin.session.frame_interval_s, cal.image_size, twin.gray[cam.name])
        frames_out = render_twin_frames(one, {cam.name: cal}, t, twin.trajectory(t), twin.motion, imaging,
                                        seed + 101 * i, gray=(cam.name,) if twin.gray[cam.name] else ())
        for _, k, img in progress(frames_out, desc=f"twin {cam.name}", total=len(t), unit="frame"):
            sink.write(int(counters[k]), img)
        sink.close()
        stamps = Path(out_dir) / f"{cam.name}_timestamps.csv"
        write_timestamps(stamps, counters, t)
        cameras.append(dataclasses.replace(cam, source=source, timestamps=stamps))
    return dataclasses.replace(twin.session, path=Path(out_dir), cameras=tuple(cameras))


def nominal_frames(twin: Twin, camera: str) -> pd.DataFrame:
    """Every counter from the first to the last of the camera's frames at k * frame_interval_s."""
    f = twin.frames[camera]["frame"].to_numpy()
    k = np.arange(f.min(), f.max() + 1)
    return pd.DataFrame({"frame": k, "t_s": k * twin.session.frame_interval_s})


def exact_tracks(twin: Twin, *, blur: bool = False, jitter: bool = False, drops: bool = False,
                 sigma_px: dict[str, float] | None = None, rng: np.random.Generator | None = None,
                 calibrations: dict[str, CameraCalibration] | None = None) -> pd.DataFrame:
    """tracks.csv rows of the markers' projections, each imaging effect on or off.

    blur: the mean projection over the exposure instead of the mid-exposure one; jitter:
    the session's recorded frame times instead of k * frame_interval_s; drops: only the
    frames the session has; sigma_px: Gaussian pixel noise per camera; calibrations: the
    cameras that *see* (default: the twin's), e.g. a perturbed draw.
    """
    rows = []
    for cam in twin.session.cameras:
        cal = (calibrations or twin.calibrations)[cam.name]
        frames = twin.frames[cam.name]
        if not drops:
            full = nominal_frames(twin, cam.name)
            recorded = dict(zip(frames["frame"], frames["t_s"]))
            full["t_s"] = [recorded.get(k, t) for k, t in zip(full["frame"], full["t_s"])]
            frames = full
        counters = frames["frame"].to_numpy()
        t = frames["t_s"].to_numpy(float) if jitter else counters * twin.session.frame_interval_s
        n_sub = BLUR_SUBSTEPS if blur else 1
        sub = np.concatenate([exposure_times(tk, twin.exposure_s[cam.name], n_sub) for tk in t])
        P = twin.marker_positions(sub)  # (N * n_sub, n_markers, 3)
        uv = np.full(P.shape[:2] + (2,), np.nan)
        ok = np.isfinite(P).all(axis=2)
        uv[ok] = cal.project(P[ok])
        uv = np.nanmean(uv.reshape(len(t), -1, P.shape[1], 2), axis=1) if n_sub > 1 else uv
        if sigma_px:
            uv = uv + (rng or np.random.default_rng(0)).normal(0.0, sigma_px[cam.name], uv.shape)
        rows.append(_rows(cam.name, counters, t, uv, twin.session, cal))
    return pd.concat(rows, ignore_index=True)


def _rows(camera: str, counters, t, uv: np.ndarray, session: Session, cal: CameraCalibration) -> pd.DataFrame:
    """tracks.csv rows (N * n_markers) from uv (N, n_markers, 2); off-image or NaN is 'missing'."""
    w, h = cal.image_size
    inside = np.isfinite(uv).all(axis=2) & (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
    n, m = uv.shape[:2]
    return pd.DataFrame({
        "frame": np.repeat(counters, m), "t_s": np.repeat(t, m), "camera": camera,
        "marker": np.tile([mk.name for mk in session.markers], n),
        "u_px": np.where(inside, uv[..., 0], np.nan).ravel(), "v_px": np.where(inside, uv[..., 1], np.nan).ravel(),
        "quality": 1.0, "status": np.where(inside, "ok", "missing").ravel()})


def add_pixel_noise(tracks: pd.DataFrame, sigma_px: dict[str, float], rng: np.random.Generator) -> pd.DataFrame:
    """A copy of tracks with Gaussian noise of sigma_px[camera] added to u_px, v_px."""
    out = tracks.copy()
    s = out["camera"].map(sigma_px).fillna(0.0).to_numpy(float)
    for col in ("u_px", "v_px"):
        out[col] = out[col].to_numpy(float) + s * rng.standard_normal(len(out))
    return out
