"""Camera frames from a PNG folder or a video file, with their times, decoded ahead.

Frame counters and times follow the contract: in a folder, ``frame_NNNNNN.png`` carries
the counter; in a video, decoded frame i is row i of the timestamps file (its ``frame``
column is the counter). Without timestamps, t = counter * frame_interval_s. A dropped
frame is a gap in the counter, never a shift of later indices.

Images are yielded as stored (uint8 or uint16, (H, W) grey or (H, W, 3) BGR); consumers
scale by the dtype's full range (see pipeline.track_detect). A frame that cannot be
decoded, or has another size than expected (given, or the first frame's), yields
``image=None`` with an error string and a logged warning; iteration never raises for it.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import re
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
import pandas as pd

from calibration.io import SIZE_GUESSED, CameraCalibration
from pipeline.errors import DataError
from pipeline.log_once import warn_once
from pipeline.png_decode import decode_png
from pipeline.session import Camera

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".avi", ".mkv", ".mp4", ".mov")
_FRAME_RE = re.compile(r"^frame_(\d+)\.png$", re.IGNORECASE)  # any digit count; .PNG too
_AHEAD = 16  # frames decoded ahead of the consumer


@dataclass(frozen=True)
class Frame:
    counter: int  # the camera's frame counter
    t_s: float  # camera clock, middle of exposure
    image: np.ndarray | None  # (H, W) or (H, W, 3), uint8/uint16; None when unreadable
    error: str | None = None
    picture: str = ""  # a video codec's picture type ("I" intra, "P"/"B" predicted); "" for PNG or unknown


def _read_timestamps(path: Path) -> pd.DataFrame:
    """timestamps.csv -> DataFrame(frame int, t_s float); DataError naming the file."""
    try:
        ts = pd.read_csv(path, skipinitialspace=True)  # "frame, t_s" as a spreadsheet writes it
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: cannot read timestamps ({exc})") from None
    ts.columns = [str(c).strip() for c in ts.columns]
    for col in ("frame", "t_s"):
        if col not in ts.columns:
            raise DataError(f"{path}: missing column '{col}' (have: {', '.join(ts.columns)})")
    ts = ts[["frame", "t_s"]].copy()
    for col in ("frame", "t_s"):  # a cell that is not a number, named by its line (the header is line 1)
        number = pd.to_numeric(ts[col], errors="coerce")
        bad = np.flatnonzero(number.isna().to_numpy())
        if bad.size:
            raw = ts[col].iloc[bad[0]]
            raise DataError(f"{path}: line {bad[0] + 2}: '{col}' is " + ("empty" if pd.isna(raw) else f"{str(raw)!r}, not a number"))
        ts[col] = number
    frame = ts["frame"].to_numpy(float)
    fractional = np.flatnonzero(frame != np.round(frame))
    if fractional.size:
        raise DataError(f"{path}: line {fractional[0] + 2}: 'frame' is {frame[fractional[0]]:g}, not an integer")
    back = np.flatnonzero(np.diff(frame) <= 0)
    if back.size:  # a repeated or reordered counter, named by its line (the header is line 1)
        i = int(back[0])
        raise DataError(f"{path}: line {i + 3}: 'frame' {frame[i + 1]:g} does not increase on line {i + 2}'s "
                        f"{frame[i]:g}: frame counters must be increasing integers")
    t = ts["t_s"].to_numpy(float)
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:  # a clock that runs back or stands still: no frame order to trust
        i = int(back[0])
        raise DataError(f"{path}: 't_s' must increase with 'frame': frame {ts['frame'].iloc[i + 1]} at "
                        f"{t[i + 1]:g} s does not follow frame {ts['frame'].iloc[i]} at {t[i]:g} s")
    return pd.DataFrame({"frame": ts["frame"].astype(np.int64), "t_s": t})


def png_frame_files(folder: Path) -> dict[int, Path]:
    """{counter: path} of the frame_NNNNNN.png files in folder, by counter."""
    files = {}
    for p in folder.iterdir():
        m = _FRAME_RE.match(p.name)
        if m:
            files[int(m.group(1))] = p
    return dict(sorted(files.items()))


def _video_frame_count(path: Path) -> int:
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise DataError(f"{path}: video cannot be opened")
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def _source_kind(camera: Camera) -> str:
    src = camera.source
    if src.is_dir():
        return "png"
    if src.suffix.lower() in VIDEO_SUFFIXES and src.is_file():
        return "video"
    if not src.exists():
        raise DataError(f"camera '{camera.name}': {src}: not found (its [[camera]] source in session.toml)")
    raise DataError(f"camera '{camera.name}': {src}: neither a frame folder nor a video file")


def frame_index(camera: Camera, frame_interval_s: float) -> pd.DataFrame:
    """Counters and times of every frame, without decoding: DataFrame(frame, t_s).

    For a video without timestamps the count is the container's (a truncated video then
    yields fewer frames; iteration reports the shortfall).
    """
    index = _frame_index(camera, frame_interval_s)
    _note_dropped(camera, index["frame"].to_numpy())
    return index


def _note_dropped(camera: Camera, counters: np.ndarray) -> None:
    """One INFO line per camera when its frame counters have gaps (dropped frames: gaps in time)."""
    missing = int(counters[-1] - counters[0] + 1 - counters.size) if counters.size else 0
    if missing > 0:
        warn_once(log, ("dropped", camera.name, str(camera.source), missing),
                  "camera '%s': %d frame counter(s) missing between %d and %d: dropped frames, left as gaps in time",
                  camera.name, missing, int(counters[0]), int(counters[-1]), level=logging.INFO)


def _frame_index(camera: Camera, frame_interval_s: float) -> pd.DataFrame:
    kind = _source_kind(camera)
    ts = _read_timestamps(camera.timestamps) if camera.timestamps is not None else None
    if kind == "png":
        counters = np.fromiter(png_frame_files(camera.source).keys(), dtype=np.int64)
        if len(counters) == 0:
            others = sorted({f.suffix.lower() for f in camera.source.iterdir() if f.name.startswith("frame_")} - {".png"})
            found = f" (found frame_* files with {', '.join(others)}: the contract's frame folders hold PNG)" if others else ""
            raise DataError(f"camera '{camera.name}': {camera.source}: no frame_NNNNNN.png files{found}")
        times = counters * frame_interval_s
        if ts is not None:
            t_map = pd.Series(ts["t_s"].to_numpy(), index=ts["frame"].to_numpy())
            found = t_map.reindex(counters).to_numpy()
            if np.isnan(found).any():
                log.warning("%s: %d frames have no timestamp; using counter * frame_interval_s",
                            camera.timestamps, int(np.isnan(found).sum()))
            times = np.where(np.isnan(found), times, found)
        return pd.DataFrame({"frame": counters, "t_s": times})
    if ts is not None:
        return ts.reset_index(drop=True)
    n = _video_frame_count(camera.source)
    counters = np.arange(n, dtype=np.int64)
    return pd.DataFrame({"frame": counters, "t_s": counters * frame_interval_s})


def _decode_png(path: Path) -> tuple[np.ndarray | None, str | None]:
    """(image, None) or (None, error); pipeline.png_decode first, OpenCV for what it leaves (see there)."""
    unreadable = f"{path.name}: missing, truncated or not a PNG"
    try:
        data = path.read_bytes()
    except OSError:
        return None, unreadable
    image = decode_png(data)
    if image is not None:
        return image, None
    if not data:
        return None, unreadable  # cv2.imdecode asserts on an empty buffer
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # some corrupt files raise instead of returning None
        return None, f"{path.name}: cannot decode ({exc})"
    if image is None:
        return None, unreadable
    return image, None


class FrameSource:
    """Iterable of :class:`Frame` in counter order; decodes ahead on background threads.

    workers: PNG decode threads of this camera; 0 decodes each frame in the consumer's own
    thread, when every core already has a camera's thread (see pipeline.track.decode_workers).
    A video is always read by one background thread (a capture is sequential).
    """

    def __init__(self, camera: Camera, frame_interval_s: float, image_size: tuple[int, int] | None = None,
                 workers: int = 2):
        self.camera = camera
        self.kind = _source_kind(camera)
        self.index = frame_index(camera, frame_interval_s)
        self.workers = workers
        self._size = None if image_size is None else tuple(image_size)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def chroma_subsampled(self) -> bool:
        """True for a video whose codec stores colour at reduced resolution (4:2:0, 4:2:2)."""
        if self.kind != "video":
            return False
        cap = cv2.VideoCapture(str(self.camera.source), cv2.CAP_FFMPEG)
        try:
            return int(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)).to_bytes(4, "little") in _SUBSAMPLED_FORMATS
        finally:
            cap.release()

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height): as given, else that of the first readable frame."""
        if self._size is None:
            for frame in self:
                if frame.image is not None:
                    break
            if self._size is None:
                raise DataError(f"camera '{self.camera.name}': {self.camera.source}: no readable frame")
        return self._size

    def _checked(self, counter: int, t_s: float, image, error, picture: str = "") -> Frame:
        """Enforce one image size per camera; warn about every bad frame."""
        if image is not None:
            size = (image.shape[1], image.shape[0])
            if self._size is None:
                self._size = size
            elif size != self._size:
                error = f"size {size[0]}x{size[1]} differs from {self._size[0]}x{self._size[1]}"
                image = None
        if error is not None:
            log.warning("camera '%s': frame %d: %s", self.camera.name, counter, error)
        return Frame(counter, t_s, image, error, picture)

    def __iter__(self) -> Iterator[Frame]:
        rows = zip(self.index["frame"].tolist(), self.index["t_s"].tolist())
        if self.kind == "png":
            yield from self._iter_png(rows)
        else:
            yield from self._iter_video(rows)

    def _iter_png(self, rows) -> Iterator[Frame]:
        files = png_frame_files(self.camera.source)
        if self.workers == 0:
            for counter, t in rows:
                yield self._checked(counter, t, *_decode_png(files[counter]))
            return
        with ThreadPoolExecutor(max_workers=self.workers) as pool:
            pending: deque = deque()
            rows = iter(rows)
            for counter, t in rows:
                pending.append((counter, t, pool.submit(_decode_png, files[counter])))
                if len(pending) >= _AHEAD:
                    break
            while pending:
                counter, t, fut = pending.popleft()
                nxt = next(rows, None)
                if nxt is not None:
                    pending.append((*nxt, pool.submit(_decode_png, files[nxt[0]])))
                yield self._checked(counter, t, *fut.result())

    def _iter_video(self, rows) -> Iterator[Frame]:
        q: queue.Queue = queue.Queue(maxsize=_AHEAD)
        stop = threading.Event()
        thread = threading.Thread(target=_video_reader, args=(self.camera.source, q, stop), daemon=True)
        thread.start()
        try:
            decoded_all = True
            for counter, t in rows:
                image, picture = q.get() if decoded_all else (None, "")
                if image is None and decoded_all:
                    decoded_all = False
                    log.warning("camera '%s': %s: video ends before frame %d (listed in the index)",
                                self.camera.name, self.camera.source.name, counter)
                if image is None:
                    yield Frame(counter, t, None, "not decoded: video ended early")
                    continue
                yield self._checked(counter, t, image, None, picture)
            if decoded_all and q.get()[0] is not None:
                log.warning("camera '%s': %s: the video has more frames than the %d its index lists (%s); the rest "
                            "are ignored", self.camera.name, self.camera.source.name, len(self.index),
                            "timestamps file" if self.camera.timestamps is not None else "container's frame count")
        finally:
            stop.set()
            thread.join()


_GREY_FORMATS = (b"Y800", b"GREY", b"Y16 ", b"Y1\x00\x10")  # FourCCs of grey pixel formats
_SUBSAMPLED_FORMATS = (b"I420", b"IYUV", b"YV12", b"NV12", b"NV21", b"YUY2", b"YUYV", b"UYVY", b"Y42B", b"YV16",
                       b"Y41B", b"J420", b"J422")  # FourCCs of YUV formats with subsampled chroma


def _open_video(path: Path) -> cv2.VideoCapture:
    """A capture that returns (H, W) grey for grey videos and (H, W, 3) BGR otherwise.

    CONVERT_RGB=0 keeps grey videos grey (no 3x copy), but on colour formats it returns
    the luma plane only, so it is chosen from the codec's pixel format.
    """
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    fourcc = int(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)).to_bytes(4, "little")
    if fourcc in _GREY_FORMATS:
        cap.release()
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
    return cap


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _video_reader(path: Path, q: queue.Queue, stop: threading.Event) -> None:
    """Decode a video sequentially into ``q`` as (image, picture type) (one thread: a capture is
    sequential); (None, "") ends it."""
    cap = _open_video(path)
    try:
        while not stop.is_set():
            ok, image = cap.read()
            if not ok or not _put(q, (image, _picture_type(cap)), stop):
                break
    finally:
        cap.release()
        _put(q, (None, ""), stop)


def _picture_type(cap: cv2.VideoCapture) -> str:
    """The last decoded frame's picture type ("I", "P", "B"), "" when the backend does not say."""
    code = int(cap.get(cv2.CAP_PROP_FRAME_TYPE))
    return chr(code) if code in _PICTURE_TYPES else ""


_PICTURE_TYPES = (ord("I"), ord("P"), ord("B"), ord("S"))  # FFmpeg's av_get_picture_type_char: intra, predicted,
#                                                            bi-predicted, S(GMC) predicted


# Codecs that compress each frame on its own (FourCCs as FFmpeg reports them, lower case). Any
# other video codec predicts frames from earlier ones, which makes tracked centres lag the
# motion (docs/fit.md, "inter-frame video codecs bias the damping").
INTRA_FRAME_CODECS = frozenset({"mjpg", "mjpa", "mjpb", "jpeg", "ffv1", "png ", "mpng", "hfyu", "ffvh", "utvd",
                                "ulrg", "ulra", "uly0", "uly2", "apch", "apcn", "apcs", "apco", "ap4h", "avdn",
                                "raw ", "rgb ", "y800", "grey", "i420", "yv12", "yuy2", "uyvy"})


def inter_frame_codec(camera: Camera) -> str | None:
    """The FourCC of the camera's video codec when it predicts frames from earlier ones (mp4v,
    H.264, ...), None for frame folders, intra-frame codecs and videos that do not open."""
    if _source_kind(camera) != "video":
        return None
    cap = cv2.VideoCapture(str(camera.source), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            return None
        fourcc = (int(cap.get(cv2.CAP_PROP_FOURCC)) & 0xFFFFFFFF).to_bytes(4, "little").decode("latin-1")
    finally:
        cap.release()
    return None if fourcc.lower() in INTRA_FRAME_CODECS or not fourcc.strip("\x00") else fourcc


def open_frames(camera: Camera, frame_interval_s: float,
                image_size: tuple[int, int] | None = None, workers: int = 2) -> FrameSource:
    """The frames of one camera (see module docstring); DataError when the source is unusable.

    image_size (width, height), e.g. the calibration's: frames of another size are bad
    frames; without it, the first readable frame sets the size. workers: see FrameSource.
    """
    return FrameSource(camera, frame_interval_s, image_size, workers)


def calibration_for_frames(camera: Camera, cal: CameraCalibration, frame_interval_s: float) -> CameraCalibration:
    """The calibration, checked against the camera's frames (its first readable one).

    A file without image_size gets the frames' size. Otherwise a DataError when the sizes
    differ: pixels of another size mean another sensor window or scaling, the intrinsics do
    not apply, and every frame would be a bad frame (one warning each) before a later stage
    failed for want of tracks.
    """
    frame_size = tuple(open_frames(camera, frame_interval_s).image_size)
    if cal.extra.pop(SIZE_GUESSED, False):
        log.info("camera '%s': %s states no image_size: the frames' %dx%d is used", camera.name, camera.calibration,
                 *frame_size)
        return dataclasses.replace(cal, image_size=frame_size)
    if frame_size == tuple(cal.image_size):
        return cal
    origin = (f"{camera.calibration} (key image_size)" if camera.calibration is not None
              else f"its board images {camera.intrinsics_images}")
    raise DataError(f"camera '{camera.name}': its frames ({camera.source}) are {frame_size[0]}x{frame_size[1]} but "
                    f"its calibration, from {origin}, is for {cal.image_size[0]}x{cal.image_size[1]}")
