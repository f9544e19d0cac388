"""A shortened copy of a session (its first seconds), for quick looks, the notebook and tests.

The copy holds session.toml and every input file unchanged except that frame folders keep
only the frames whose time (timestamps.csv, else counter * frame_interval_s) is below
``duration_s``, and timestamps files only those rows. A video is copied whole (cutting it
would re-encode it) but its timestamps file is cut, or written when it has none: frames
are read only as far as the timestamps file lists them (the contract's video index). The
platform log is copied whole (a longer log still covers the video).
``results/`` and ``truth/`` are not copied except ``truth/truth.csv`` cut to the same span.
The source session is only read.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pipeline.errors import InputError
from pipeline.frames import VIDEO_SUFFIXES, png_frame_files
from pipeline.io_utils import write_csv_atomic
from pipeline.session import load_session

log = logging.getLogger(__name__)


def shortened_copy(src: Path, dest: Path, duration_s: float) -> Path:
    """Copy session ``src`` to ``dest`` (must not exist) keeping camera time < duration_s."""
    src, dest = Path(src), Path(dest)
    if duration_s <= 0:
        raise InputError(f"duration must be positive, got {duration_s:g} s")
    if dest.exists():
        raise InputError(f"{dest}: already exists; give a new folder for the shortened copy")
    session = load_session(src)
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("results", "truth", "*.png", "*.PNG"))
    for path in src.rglob("*.png"):  # board and calibration images outside camera folders
        if not any(path.parent == cam.source for cam in session.cameras):
            _copy(path, dest / path.relative_to(src))
    for cam in session.cameras:
        has_index = cam.timestamps is not None and cam.timestamps.exists()
        if has_index:
            _cut_timestamps(cam.timestamps, dest / cam.timestamps.relative_to(src), duration_s)
        if cam.source.suffix.lower() in VIDEO_SUFFIXES:
            if not has_index:
                index = cam.timestamps or cam.source.with_name(f"{cam.source.stem}_timestamps.csv")
                _write_video_index(cam.source, dest / index.relative_to(src), session.frame_interval_s, duration_s)
            continue
        _copy_frames(cam.source, dest / cam.source.relative_to(src), cam.timestamps if has_index else None,
                     session.frame_interval_s, duration_s)
    truth = src / "truth" / "truth.csv"
    if truth.exists():
        table = pd.read_csv(truth)
        write_csv_atomic(dest / "truth" / "truth.csv", table[table["t_s"] < duration_s])
    return dest


def _copy(path: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(path, target)


def _cut_timestamps(path: Path, target: Path, duration_s: float) -> None:
    table = pd.read_csv(path)
    write_csv_atomic(target, table[table["t_s"] < duration_s])


def _write_video_index(video: Path, index: Path, frame_interval_s: float, duration_s: float) -> None:
    """A timestamps file for a video that has none: counter k at k * interval, t < duration_s."""
    capture = cv2.VideoCapture(str(video))
    n_video = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None  # 0 when the container does not say
    capture.release()
    n = int(np.ceil(duration_s / frame_interval_s))
    k = np.arange(min(n, n_video) if n_video else n)
    write_csv_atomic(index, pd.DataFrame({"frame": k, "t_s": k * frame_interval_s}))


def _copy_frames(folder: Path, target: Path, timestamps: Path | None, frame_interval_s: float,
                 duration_s: float) -> None:
    """frame_NNNNNN.png with t < duration_s (time from timestamps, else counter * interval)."""
    times: dict[int, float] = {}
    if timestamps is not None:
        table = pd.read_csv(timestamps)
        times = dict(zip(table["frame"].astype(int), table["t_s"].astype(float)))
    for counter, frame in png_frame_files(folder).items():
        if times.get(counter, counter * frame_interval_s) < duration_s:
            _copy(frame, target / frame.name)
