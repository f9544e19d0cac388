"""Writing what the rig would record: frame folders or videos, timestamps, the platform log."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.io_utils import write_csv_atomic
from pipeline.model import PlatformMotion
from pipeline.synth.scenario import VIDEO_FORMATS, PlatformLogSpec

PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 3]
JPEG_PARAMS = [cv2.IMWRITE_JPEG_QUALITY, 92]


def write_image(path: Path, image: np.ndarray) -> None:
    """PNG or JPEG (by suffix) of an (H, W) or (H, W, 3) uint8 image; raises DataError on failure."""
    params = JPEG_PARAMS if path.suffix.lower() in (".jpg", ".jpeg") else PNG_PARAMS
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image, params):
        raise DataError(f"{path}: could not write image")


class FrameSink:
    """Frames of one camera, in order: frame_NNNNNN.png in a folder, or a video file."""

    def __init__(self, path: Path, fmt: str, fps: float, size: tuple[int, int], gray: bool):
        self.path, self.fmt = path, fmt
        self.video = None
        if fmt != "png":
            fourcc = cv2.VideoWriter_fourcc(*VIDEO_FORMATS[fmt])
            self.video = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, fourcc, fps, size, not gray)
            if not self.video.isOpened():
                raise DataError(f"{path}: OpenCV cannot write {VIDEO_FORMATS[fmt]} video here")
        else:
            path.mkdir(parents=True, exist_ok=True)

    def write(self, counter: int, image: np.ndarray) -> None:
        if self.video is not None:
            self.video.write(image)
        else:
            write_image(self.path / f"frame_{counter:06d}.png", image)

    def close(self) -> None:
        if self.video is not None:
            self.video.release()


def frame_schedule(n_frames: int, interval_s: float, phase_s: float, jitter_s: float, drop_probability: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Counters (n,) and mid-exposure times (n,) of the frames a camera delivers.

    Frame k is due at k * interval_s + phase_s, off by Gaussian jitter (clipped at 0.4
    intervals so frames stay in order); each frame is lost with drop_probability.
    """
    k = np.arange(n_frames)
    jitter = np.clip(rng.normal(0.0, jitter_s, n_frames), -0.4 * interval_s, 0.4 * interval_s) if jitter_s else 0.0
    kept = rng.random(n_frames) >= drop_probability
    kept[0] = True  # the record starts with its first frame
    return k[kept], (k * interval_s + phase_s + jitter)[kept]


def write_timestamps(path: Path, counters: np.ndarray, times: np.ndarray) -> None:
    write_csv_atomic(path, pd.DataFrame({"frame": counters, "t_s": times}))


def write_platform_log(path: Path, motion: PlatformMotion, spec: PlatformLogSpec, t_end_camera: float,
                       rng: np.random.Generator) -> None:
    """platform.csv on the platform's clock, t_platform = offset + (1 + drift) t_camera,
    sampled at spec.rate_hz from (t(0) - margin) to (t(t_end) + margin), Gaussian angle noise."""
    scale = 1.0 + spec.drift_ppm * 1e-6
    t0 = max(0.0, spec.offset_s - spec.margin_s)
    t1 = spec.offset_s + scale * t_end_camera + spec.margin_s
    t_p = np.arange(np.ceil(t0 * spec.rate_hz), np.floor(t1 * spec.rate_hz) + 1) / spec.rate_hz
    roll, pitch, yaw, trans = motion.pose((t_p - spec.offset_s) / scale)
    noise = lambda: rng.normal(0.0, spec.noise_deg, t_p.size)  # noqa: E731
    write_csv_atomic(path, pd.DataFrame({
        "t_s": t_p, "roll_deg": np.degrees(roll) + noise(), "pitch_deg": np.degrees(pitch) + noise(),
        "yaw_deg": np.degrees(yaw) + noise(), "surge_m": trans[:, 0], "sway_m": trans[:, 1], "heave_m": trans[:, 2],
    }))
