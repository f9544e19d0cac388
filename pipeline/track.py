"""tracks.csv: every marker in every camera and frame, with a sub-pixel centre and a status.

Per camera and frame each marker is searched in a box around its prediction: a
constant-velocity extrapolation of its last two accepted centres (in time, so dropped
frames are handled), or its last centre while briefly lost, or, when never seen or lost
for LOST_FRAMES frames, the whole image region the rig's geometry allows
(pipeline.track_identify). Large boxes are searched on a downsampled image first and
refined at full resolution. Blobs that are too thin (cables), of the wrong size, or too
far from the marker they hang on are ``rejected``; look-alikes are assigned jointly. An
accepted colour blob's centre in a chroma-subsampled video is that of a circle fitted to its
silhouette (pipeline.track_centre); elsewhere the blob's centroid.
The cameras are tracked concurrently, one thread each; a camera's PNG frames are decoded in its
own thread when the cameras fill the cores, else ahead on the spare ones (:func:`decode_workers`).
"""

from __future__ import annotations

import logging
import math
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from calibration.io import CameraCalibration
from pipeline.errors import DataError
from pipeline.frames import Frame, open_frames
from pipeline.progress import progress
from pipeline.session import Session
from pipeline.track_centre import contrast_centroid, edge_signal_bright, silhouette_centre
from pipeline.track_detect import (Blob, bright_score, color_reference, color_score, crop, data_full_scale,
                                   find_blobs)
from pipeline.track_identify import (MarkerPrior, assign, blob_problem, blob_quality, cable_limits, merge_blob,
                                     cable_violations, marker_priors)

log = logging.getLogger(__name__)

COLUMNS = ["frame", "t_s", "camera", "marker", "u_px", "v_px", "quality", "status", "picture"]  # picture: extension
LOST_FRAMES = 5
MIN_GREY_CONTRAST = 0.04  # of full scale: a small colour blob's grey contrast for its grey centroid
COARSE_PX = 160_000  # boxes with more pixels are searched downsampled first


@dataclass
class _State:
    history: deque = field(default_factory=lambda: deque(maxlen=2))  # (t_s, uv (2,))
    lost: int = 0


def _scorer(prior: MarkerPrior):
    """Score function (ROI, the data's full scale) -> (h, w) float32 for this marker's appearance."""
    if prior.marker.appearance == "bright":
        return bright_score
    direction, rel = color_reference(prior.marker.bgr)
    return lambda roi, scale: color_score(roi, direction, rel, scale)


class CameraTracker:
    """Tracks all markers of a session in one camera, frame by frame."""

    def __init__(self, session: Session, cal: CameraCalibration, silhouette: bool = False):
        """silhouette: centre colour markers by their silhouette (for chroma-subsampled video)."""
        self.camera = cal.camera
        self.silhouette = silhouette
        self.priors = marker_priors(session, cal)
        self.limits = cable_limits(session, cal, self.priors)
        self.states = {name: _State() for name in self.priors}
        self.scorers = {name: _scorer(p) for name, p in self.priors.items()}
        self.groups: dict[tuple, list[str]] = {}
        for name, prior in self.priors.items():
            self.groups.setdefault(prior.group, []).append(name)
        self._warned_grey = False
        self._scored: list[tuple] = []
        self.scale: float | None = None  # the data's full scale, from the camera's first frame (data_full_scale)

    def predict(self, name: str, t_s: float) -> tuple[np.ndarray, float, tuple[int, int, int, int]]:
        """Prediction (2,) px, reach (px) and search box (x0, y0, x1, y1) for one marker."""
        prior, state = self.priors[name], self.states[name]
        r = prior.radius_px
        if not state.history:
            x0, y0, x1, y1 = prior.region
            return prior.expected_uv, math.hypot(x1 - x0, y1 - y0), prior.region
        t1, p1 = state.history[-1]
        if len(state.history) == 2 and state.lost == 0:
            t0, p0 = state.history[0]
            v = (p1 - p0) / max(t1 - t0, 1e-9)
            pred = p1 + v * (t_s - t1)
            reach = 2 * r + 0.5 * float(np.linalg.norm(v)) * (t_s - t1) + 6
        else:
            pred, reach = p1, 6 * r + 20 * (1 + state.lost)
        half = reach + 2 * r
        box = (int(pred[0] - half), int(pred[1] - half), int(pred[0] + half) + 1, int(pred[1] + half) + 1)
        reg = prior.region
        box = (max(box[0], reg[0]), max(box[1], reg[1]), min(box[2], reg[2]), min(box[3], reg[3]))
        return pred, reach, box

    def _detect(self, image: np.ndarray, box, name: str) -> list[Blob]:
        roi, off = crop(image, box)
        if roi.size == 0:
            return []
        score_fn, r = self.scorers[name], self.priors[name].radius_px
        min_area = max(3.0, 0.05 * np.pi * r * r)
        pixels = roi.shape[0] * roi.shape[1]
        if pixels <= COARSE_PX:
            score = score_fn(roi, self.scale)
            self._scored.append((self.priors[name].group, off, score))
            return find_blobs(score, off, min_area)
        k = math.ceil(math.sqrt(pixels / COARSE_PX))
        small = cv2.resize(roi, (roi.shape[1] // k, roi.shape[0] // k), interpolation=cv2.INTER_AREA)
        blobs = []
        for coarse in find_blobs(score_fn(small, self.scale), (0, 0), max(1.0, min_area / (k * k))):
            cu, cv_, half = off[0] + (coarse.u + 0.5) * k, off[1] + (coarse.v + 0.5) * k, 3 * coarse.radius * k + 4
            sub, sub_off = crop(image, (int(cu - half), int(cv_ - half), int(cu + half) + 1, int(cv_ + half) + 1))
            fine = find_blobs(score_fn(sub, self.scale), sub_off, min_area)
            if fine:
                blobs.append(max(fine, key=lambda b: b.area))
        return blobs

    def process(self, frame: Frame) -> list[tuple]:
        """Rows (frame, t_s, camera, marker, u, v, quality, status) for one frame."""
        results: dict[str, tuple] = {}
        self._scored = []  # (group, offset (x0, y0), score (h, w)) of this frame's search boxes
        if frame.image is None:
            results = {name: (np.nan, np.nan, 0.0, "missing") for name in self.priors}
        else:
            if self.scale is None:
                self.scale = data_full_scale(frame.image)
            for names in self.groups.values():
                results.update(self._process_group(frame, names))
        self._check_cables(results)
        self._check_overlaps(results)
        self._update(frame.t_s, results)
        return [(frame.counter, frame.t_s, self.camera, name, *results[name], frame.picture) for name in self.priors]

    def _process_group(self, frame: Frame, names: list[str]) -> dict[str, tuple]:
        image = frame.image
        if image.ndim == 2 and self.priors[names[0]].marker.appearance == "color":
            if not self._warned_grey:
                log.warning("camera '%s': frame %d is grey: colour markers cannot be seen in it (missing); later "
                            "grey frames are not named", self.camera, frame.counter)
                self._warned_grey = True
            return {name: (np.nan, np.nan, 0.0, "missing") for name in names}
        preds, reach, blobs = {}, {}, []
        for name in names:
            preds[name], reach[name], box = self.predict(name, frame.t_s)
            for blob in self._detect(image, box, name):
                merge_blob(blobs, blob)
        # a blob's problem depends on the marker it is taken for (look-alikes differ in size)
        problems = {name: [blob_problem(b, self.priors[name]) for b in blobs] for name in names}
        chosen = assign(names, blobs, preds, reach, {n: [p is None for p in problems[n]] for n in names})
        out, taken = {}, set(chosen.values())
        for name in names:
            if name in chosen:
                blob = blobs[chosen[name]]
                u, v = self._centre(image, blob, name)
                out[name] = (u, v, blob_quality(blob, self.priors[name]), "ok")
                continue
            near = [i for i, b in enumerate(blobs) if problems[name][i] and i not in taken
                    and np.hypot(b.u - preds[name][0], b.v - preds[name][1]) <= reach[name]]
            if near:
                i = min(near, key=lambda j: np.hypot(blobs[j].u - preds[name][0], blobs[j].v - preds[name][1]))
                log.debug("camera '%s' frame %d marker '%s': rejected, %s", self.camera, frame.counter, name,
                          problems[name][i])
                out[name] = (blobs[i].u, blobs[i].v, blob_quality(blobs[i], self.priors[name]), "rejected")
            else:
                out[name] = (np.nan, np.nan, 0.0, "missing")
        return out

    def _centre(self, image: np.ndarray, blob: Blob, name: str) -> tuple[float, float]:
        """The centre (u, v) px: the silhouette's (pipeline.track_centre) for colour markers in
        chroma-subsampled video, else the blob's centroid.

        In a 4:2:0 video the colour score is at half resolution; the silhouette's edges are
        found in the full-resolution grey level, guided by the score. With full-resolution
        colour (PNG, lossless video) and for bright markers (under a ring light) the centroid
        is the less noisy (docs/tracking.md gives both methods' figures).
        """
        if not self.silhouette or self.priors[name].marker.appearance != "color":
            return blob.u, blob.v
        half = int(2.0 * blob.radius + 8)
        box = (int(blob.u) - half, int(blob.v) - half, int(blob.u) + half + 2, int(blob.v) + half + 2)
        roi, (x0, y0) = crop(image, box)
        guide = self._cached_score(self.priors[name].group, x0, y0, roi.shape[:2])
        if guide is None:
            guide = self.scorers[name](roi, self.scale)
        grey = edge_signal_bright(roi)
        fit = silhouette_centre(grey, (blob.u - x0, blob.v - y0), blob.radius, guide, passes=1)
        if fit is None:
            fit = contrast_centroid(grey, (blob.u - x0, blob.v - y0), blob.radius, MIN_GREY_CONTRAST * self.scale)
        return (blob.u, blob.v) if fit is None else (float(fit[0] + x0), float(fit[1] + y0))

    def _cached_score(self, group: tuple, x0: int, y0: int, shape: tuple[int, int]) -> np.ndarray | None:
        """The score (h, w) at (x0, y0) cut from a search box of this frame that holds it, or None."""
        h, w = shape
        for g, (ox, oy), score in self._scored:
            if g == group and ox <= x0 and oy <= y0 and x0 + w <= ox + score.shape[1] and y0 + h <= oy + score.shape[0]:
                return score[y0 - oy:y0 - oy + h, x0 - ox:x0 - ox + w]
        return None

    def _check_cables(self, results: dict[str, tuple]) -> None:
        ok = {n: np.array(r[:2]) for n, r in results.items() if r[3] == "ok"}
        for name in cable_violations(ok, self.limits):
            u, v, q, _ = results[name]
            results[name] = (u, v, q, "rejected")

    def _check_overlaps(self, results: dict[str, tuple]) -> None:
        """Markers whose image discs overlap are both rejected: the front one hides part of the other,
        and a colour blob cut by another marker's disc has a biased centroid (sweep 6: a deck marker
        in front of the payload put psi2 0.34 deg off, ten times its std, at full weight)."""
        ok = [(n, np.array(r[:2])) for n, r in results.items() if r[3] == "ok"]
        for i, (a, at) in enumerate(ok):
            for b, bt in ok[i + 1:]:
                if np.linalg.norm(at - bt) < self.priors[a].radius_px + self.priors[b].radius_px:
                    for name in (a, b):
                        results[name] = (*results[name][:3], "rejected")

    def _update(self, t_s: float, results: dict[str, tuple]) -> None:
        for name, (u, v, _, status) in results.items():
            state = self.states[name]
            if status == "ok":
                state.history.append((t_s, np.array([u, v])))
                state.lost = 0
            else:
                state.lost += 1
                if state.lost > LOST_FRAMES:
                    state.history.clear()


def decode_workers(concurrent_cameras: int) -> int:
    """PNG decode threads per camera: the cores left to each camera's thread, 0 (decode in the
    camera's own thread) when no core is left over.

    More decode threads than cores only adds switching: on the two-camera 960x720 benchmark
    here, two decode threads per camera took 5.4-6.0 s to decode 2 x 1000 frames and 6.6-7.1 s
    to decode and track them; each camera's thread decoding its own frames, 4.8-5.1 s and
    5.6-6.1 s (six runs each, interleaved).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    spare = cores // max(concurrent_cameras, 1)
    return spare if spare > 1 else 0


def track_camera(session: Session, camera, cal: CameraCalibration, position: int = 0,
                 workers: int = 2) -> pd.DataFrame:
    """tracks.csv rows of one camera (DataFrame with COLUMNS); position: its progress bar's line;
    workers: its PNG decode threads (pipeline.frames.FrameSource)."""
    source = open_frames(camera, session.frame_interval_s, image_size=cal.image_size, workers=workers)
    tracker = CameraTracker(session, cal, silhouette=source.chroma_subsampled)
    rows = []
    for frame in progress(source, desc=f"track {camera.name}", total=len(source), unit="frame", position=position):
        rows.extend(tracker.process(frame))
    return pd.DataFrame(rows, columns=COLUMNS)


def track_session(session: Session, calibrations: dict[str, CameraCalibration],
                  concurrent: bool = True) -> pd.DataFrame:
    """tracks.csv for all cameras: one row per camera x marker x frame (see the contract).

    concurrent: every camera on its own thread (decoding and scoring release the GIL, so
    the cores share the work); else one camera after the other. Same rows either way.
    """
    for camera in session.cameras:
        if camera.name not in calibrations:
            raise DataError(f"camera '{camera.name}': no calibration given to the tracker")
    concurrent = concurrent and len(session.cameras) > 1
    workers = decode_workers(len(session.cameras) if concurrent else 1)
    jobs = [(camera, calibrations[camera.name], i, workers) for i, camera in enumerate(session.cameras)]
    with _opencv_serial():
        if concurrent:
            with ThreadPoolExecutor(max_workers=len(jobs), thread_name_prefix="track") as pool:
                parts = list(pool.map(lambda job: track_camera(session, *job), jobs))
        else:
            parts = [track_camera(session, *job) for job in jobs]
    for (camera, *_), part in zip(jobs, parts):
        counts = part["status"].value_counts().to_dict()
        log.info("camera '%s': %s", camera.name, ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    tracks = pd.concat(parts, ignore_index=True)
    return tracks.astype({"frame": np.int64, "t_s": float, "u_px": float, "v_px": float, "quality": float})


@contextmanager
def _opencv_serial():
    """OpenCV's own worker threads off while the stage's threads (decoders and trackers) share the cores.

    On the small search boxes its parallel loops (connected components, dilation, resizing)
    cost more than they save and their workers spin on the cores the decoders need: tracking
    took 1.24 ms of CPU per 960x720 frame with them, 0.68 ms without (same rows).
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)
