"""Silhouette centres: unbiased on a shaded sphere, robust to a cable across the marker;
cameras tracked concurrently give the same tracks as one after the other;
decode threads per camera from the cores."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pandas as pd
import pytest

import synthetic_scenes as ss
from pipeline.frames import Frame
from pipeline.session import load_session
from pipeline.track import CameraTracker, decode_workers, track_session
from pipeline.track_centre import contrast_centroid, edge_signal_bright, fit_circle, silhouette_centre
from pipeline.track_detect import bright_score, color_reference, color_score, find_blobs

RED = (40, 40, 200)
WHITE = (250, 250, 250)
# hook positions spread over sub-pixel phases: world x, z offsets (m) from straight below A
OFFSETS = [(0.013 * k, -0.007 * k) for k in range(10)]


def _tracker(tmp_path, appearance):
    folder = ss.write_session(tmp_path, [np.zeros((240, 320, 3), np.uint8)], appearance=appearance,
                              hook_bgr=RED, double=False)
    return CameraTracker(load_session(folder), ss.side_camera(), silhouette=True)


def _centres(tracker, bgr, grey, cable=False, seed=0):
    """Tracked (N, 2) and true (N, 2) hook centres over OFFSETS, strongly shaded (ambient 0.35)."""
    cal, rng = ss.side_camera(), np.random.default_rng(seed)
    found, truth = [], []
    for n, (dx, dz) in enumerate(OFFSETS):
        m = ss.A_W + np.array([dx, 0.0, -ss.L1 + dz])
        img = ss.render(cal, [(m, 0.06, bgr)], cables=[(ss.A_W, m)], rng=rng, grey=grey)
        uv = cal.project(m)[0]
        if cable:  # a dark 1.5 px cable in front of the marker, 0.4 radius from its centre
            r = ss.FOCAL * 0.06 / cal.to_camera(m)[0, 2]
            p0, p1 = uv + (-2 * r, 0.4 * r - 0.5 * r), uv + (2 * r, 0.4 * r + 0.5 * r)
            line = np.zeros(img.shape[:2], np.float32)
            cv2.line(line, tuple(int(round(c * 16)) for c in p0), tuple(int(round(c * 16)) for c in p1), 1.0, 2,
                     cv2.LINE_AA, shift=4)
            dark = 1 - 0.7 * line
            img = (img * (dark[..., None] if img.ndim == 3 else dark)).astype(np.uint8)
        tracker.states = {k: type(v)() for k, v in tracker.states.items()}  # each frame from scratch
        row = tracker.process(Frame(n, n * 0.02, img))[0]
        assert row[7] == "ok"
        found.append(row[4:6])
        truth.append(uv)
    return np.array(found, float), np.array(truth)


def test_shaded_sphere_centre_unbiased(tmp_path):
    """Lit from the upper left, ambient 0.35: the colour score's weighted centroid leaned
    0.19 px toward the light (the dim limb scores low against a bright background)."""
    found, truth = _centres(_tracker(tmp_path, "color"), RED, False)
    err = found - truth
    assert np.linalg.norm(err.mean(axis=0)) <= 0.1
    assert np.linalg.norm(err, axis=1).max() <= 0.15


def test_silhouette_of_diffuse_white_sphere_in_grey():
    """The fit itself on a bright marker (the tracker keeps the centroid for those, 2.07 px
    toward the light here): 0.25 px, its unlit limb being darker than the background."""
    cal, rng = ss.side_camera(), np.random.default_rng(1)
    err = []
    for dx, dz in OFFSETS:
        m = ss.A_W + np.array([dx, 0.0, -ss.L1 + dz])
        img = ss.render(cal, [(m, 0.06, WHITE)], cables=[(ss.A_W, m)], rng=rng, grey=True)
        blob = max(find_blobs(bright_score(img)), key=lambda b: b.area)
        fit = silhouette_centre(edge_signal_bright(img), (blob.u, blob.v), blob.radius)
        err.append(fit - cal.project(m)[0])
    assert np.linalg.norm(np.mean(err, axis=0)) <= 0.3


def test_cable_across_marker_does_not_move_centre(tmp_path):
    tracker = _tracker(tmp_path, "color")
    clean, truth = _centres(tracker, RED, False)
    crossed, _ = _centres(tracker, RED, False, cable=True)
    assert np.linalg.norm(crossed - clean, axis=1).max() <= 0.2
    assert np.linalg.norm(crossed - truth, axis=1).max() <= 0.25


def test_circle_fit_rejects_outliers():
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    pts = np.stack([5 + 7 * np.cos(a), -3 + 7 * np.sin(a)], 1)
    pts[:6] += 2.5 * np.stack([np.cos(a[:6]), np.sin(a[:6])], 1)  # a cable's edge beyond the rim
    centre, radius, keep = fit_circle(pts)
    np.testing.assert_allclose(centre, [5, -3], atol=1e-6)
    assert radius == pytest.approx(7) and not keep[:6].any() and keep[6:].all()


def test_cameras_tracked_concurrently_match_sequential(tmp_path):
    frames, _ = ss.rig_frames(np.arange(20) * 0.02, np.random.default_rng(4), payload_bgr=(200, 60, 40))
    folder = ss.write_session(tmp_path, frames, payload_bgr=(200, 60, 40))
    with open(folder / "session.toml", "a") as f:
        f.write('\n[[camera]]\nname = "cam1"\nsource = "cam0"\ncalibration = "calib/cam0.json"\n')
    session = load_session(folder)
    cals = {"cam0": ss.side_camera("cam0"), "cam1": ss.side_camera("cam1")}
    together = track_session(session, cals, concurrent=True)
    apart = track_session(session, cals, concurrent=False)
    assert set(together.camera) == {"cam0", "cam1"} and (together.status == "ok").all()
    pd.testing.assert_frame_equal(together, apart)


def _disc(shape, centre, radius, ss_n=8) -> np.ndarray:
    """Coverage (h, w) in [0, 1] of a disc, supersampled ss_n x ss_n per pixel."""
    h, w = shape
    o = (np.arange(ss_n) + 0.5) / ss_n - 0.5
    ys = (np.arange(h)[:, None, None, None] + o[None, None, :, None])
    xs = (np.arange(w)[None, :, None, None] + o[None, None, None, :])
    return ((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius ** 2).mean(axis=(2, 3))


def test_small_colour_marker_centred_by_grey_level_when_chroma_is_displaced():
    """Lossy video stores chroma at half resolution and moves it with the motion vectors: a
    small marker's colour lags or leads its grey image (the sea5 sample's pivot by 5-9 ms).
    The grey-contrast centroid follows the full-resolution grey level, not the chroma."""
    rng = np.random.default_rng(4)
    shape, true, r = (31, 31), (15.3, 14.6), 3.2
    bgr, background = np.array([40.0, 200.0, 220.0]), np.array([110.0, 105.0, 100.0])
    ycc = lambda c: cv2.cvtColor(np.float32(c).reshape(1, 1, 3) / 255, cv2.COLOR_BGR2YCrCb).ravel()  # noqa: E731
    m, b = ycc(bgr), ycc(background)
    luma, chroma = _disc(shape, true, r), _disc(shape, (true[0] + 0.9, true[1] - 0.4), r)  # chroma displaced
    img = np.empty(shape + (3,), np.float32)
    img[..., 0] = b[0] + (m[0] - b[0]) * luma
    for k in (1, 2):
        img[..., k] = b[k] + (m[k] - b[k]) * chroma
    img = cv2.cvtColor(img, cv2.COLOR_YCrCb2BGR) * 255 + rng.normal(0, 1.0, shape + (3,))
    img = np.clip(img, 0, 255).astype(np.uint8)
    direction, rel = color_reference(bgr)
    score = color_score(img, direction, rel)
    blob = find_blobs(score)[0]
    assert np.hypot(blob.u - true[0], blob.v - true[1]) > 0.5, "the colour centroid follows the chroma"
    centre = contrast_centroid(edge_signal_bright(img), (blob.u, blob.v), blob.radius, 0.04 * 255)
    assert np.hypot(centre[0] - true[0], centre[1] - true[1]) < 0.1


def test_grey_contrast_centroid_refuses_a_marker_as_grey_as_its_background():
    shape = (25, 25)
    disc = _disc(shape, (12.0, 12.0), 3.0)
    grey = np.full(shape, 100.0, np.float32) + np.float32(2.0) * disc  # 2 grey levels of contrast
    assert contrast_centroid(grey, (12.0, 12.0), 3.0, 0.04 * 255) is None


def test_grey_contrast_centroid_of_a_blob_outside_its_roi_is_none():
    grey = np.full((25, 25), 100.0, np.float32)
    assert contrast_centroid(grey, (28.0, 12.0), 3.0, 0.04 * 255) is None  # its ring is in the ROI, its core is not


@pytest.mark.parametrize("cores, cameras, workers", [(2, 2, 0), (2, 1, 2), (2, 3, 0), (8, 2, 4), (1, 1, 0)])
def test_decode_threads_per_camera_fill_the_spare_cores(monkeypatch, cores, cameras, workers):
    """Each camera's thread decodes its own frames unless a core is left over for decoding ahead."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    assert decode_workers(cameras) == workers
