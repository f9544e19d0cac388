"""Tracking on small synthetic sessions: accuracy, identity of look-alikes, rejection, status."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

import synthetic_scenes as ss
from calibration import calibrate_camera
from pipeline.session import load_session
from pipeline.track import COLUMNS, track_session
from pipeline.track_detect import data_full_scale

T = np.arange(36) * 0.02


def _track(folder):
    session = load_session(folder)
    cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
    return track_session(session, cals)


def _uv(tracks, marker):
    return tracks[tracks.marker == marker][["u_px", "v_px"]].to_numpy()


@pytest.fixture(scope="module")
def lookalikes(tmp_path_factory):
    """Hook and payload of the same red, with cables: identity must come from geometry."""
    frames, truth = ss.rig_frames(T, np.random.default_rng(2))
    folder = ss.write_session(tmp_path_factory.mktemp("look"), frames)
    return _track(folder), truth


def test_columns_and_one_row_per_marker_and_frame(lookalikes):
    tracks, _ = lookalikes
    assert list(tracks.columns) == COLUMNS
    assert len(tracks) == 2 * len(T)
    assert set(tracks.status) == {"ok"}
    assert tracks.quality.between(0, 1).all() and tracks.quality.min() > 0.5


def test_subpixel_centres_and_identity(lookalikes):
    tracks, truth = lookalikes
    err_hook = np.linalg.norm(_uv(tracks, "hook") - truth[:, 0], axis=1)
    err_payload = np.linalg.norm(_uv(tracks, "payload") - truth[:, 1], axis=1)
    # 6 px and 5 px radius discs, strongly shaded: the centroid is biased < 0.25 px to the lit side
    assert err_hook.max() < 0.3 and err_payload.max() < 0.3


def test_cable_like_stripe_and_shadow_not_taken(tmp_path):
    """A red stripe (a cable painted the marker's colour) crossing the payload's path."""
    cal = ss.side_camera()
    M, K = ss.truth_points(T)
    frames = []
    for m, k in zip(M, K):
        stripe = [((100.0, 200.0), (230.0, 205.0), (40, 40, 200))]
        frames.append(ss.render(cal, [(m, 0.06, (40, 40, 200)), (k, 0.05, (200, 60, 40))],
                                cables=[(ss.A_W, m), (m, k)], stripes=stripe, rng=np.random.default_rng(len(frames))))
    folder = ss.write_session(tmp_path, frames, payload_bgr=(200, 60, 40))
    tracks = _track(folder)
    hook = tracks[tracks.marker == "hook"]
    assert (hook.status == "ok").all()
    err = np.linalg.norm(_uv(tracks, "hook") - cal.project(M), axis=1)
    assert err.max() < 0.3
    assert np.linalg.norm(_uv(tracks, "payload") - cal.project(K), axis=1).max() < 0.3


def test_hidden_marker_missing_then_reacquired(tmp_path):
    cal = ss.side_camera()
    M, K = ss.truth_points(T)
    frames = []
    for n, (m, k) in enumerate(zip(M, K)):
        spheres = [(k, 0.05, (200, 60, 40))] + ([] if 10 <= n < 20 else [(m, 0.06, (40, 40, 200))])
        frames.append(ss.render(cal, spheres, cables=[(ss.A_W, m)], rng=np.random.default_rng(n)))
    folder = ss.write_session(tmp_path, frames, payload_bgr=(200, 60, 40))
    tracks = _track(folder)
    hook = tracks[tracks.marker == "hook"].reset_index(drop=True)
    assert (hook.status[10:20] == "missing").all() and hook.u_px[10:20].isna().all()
    assert (hook.status[20:] == "ok").all()
    assert np.linalg.norm(_uv(tracks, "hook")[20:] - cal.project(M[20:]), axis=1).max() < 0.3


def test_overlapping_markers_are_rejected(tmp_path):
    """The payload swung in front of the hook for six frames: both centroids are biased there."""
    cal = ss.side_camera()
    M, K = ss.truth_points(T)
    K[10:16] = M[10:16] + np.array([0.0, -0.05, -0.04])  # towards the camera and beside the hook: discs overlap
    frames = [ss.render(cal, [(m, 0.06, (40, 40, 200)), (k, 0.05, (200, 60, 40))], cables=[(ss.A_W, m)],
                        rng=np.random.default_rng(n)) for n, (m, k) in enumerate(zip(M, K))]
    tracks = _track(ss.write_session(tmp_path, frames, payload_bgr=(200, 60, 40)))
    for name in ("hook", "payload"):  # frame 10: the payload jumped beyond its search reach (missing)
        status = tracks[tracks.marker == name].reset_index(drop=True).status
        assert (status[11:16] == "rejected").all() and (status[:10] == "ok").all() and (status[16:] == "ok").all(), name


def test_bright_markers_on_sixteen_bit_grey_with_gaps_and_a_bad_frame(tmp_path):
    """Grey 16-bit PNGs, timestamps with a dropped frame, one corrupt file."""
    cal = ss.side_camera()
    M, K = ss.truth_points(T)
    frames = [ss.render(cal, [(m, 0.06, (250, 250, 250)), (k, 0.05, (250, 250, 250))], cables=[(ss.A_W, m), (m, k)],
                        rng=np.random.default_rng(n), grey=True, dtype=np.uint16, ambient=0.85)
              for n, (m, k) in enumerate(zip(M, K))]
    counters = [n if n < 15 else n + 1 for n in range(len(T))]
    folder = ss.write_session(tmp_path, frames, appearance="bright", counters=counters,
                              timestamps=[c * 0.02 for c in counters])
    (folder / "cam0" / "frame_000005.png").write_bytes(b"garbage")
    tracks = _track(folder)
    hook = tracks[tracks.marker == "hook"].reset_index(drop=True)
    assert hook.frame.tolist() == counters
    assert hook.status[5] == "missing" and (hook.drop(index=5).status == "ok").all()
    good = hook.index != 5
    # retro-reflective spheres (ambient 0.85): intensity weights still lean to the lit side a little
    assert np.linalg.norm(_uv(tracks, "hook")[good] - cal.project(M)[good], axis=1).max() < 0.4
    assert np.linalg.norm(_uv(tracks, "payload")[good] - cal.project(K)[good], axis=1).max() < 0.4


def test_a_grey_frame_in_a_colour_camera_is_named_and_its_markers_missing(tmp_path, caplog):
    frames, _ = ss.rig_frames(T[:12], np.random.default_rng(8))
    frames[7] = cv2.cvtColor(frames[7], cv2.COLOR_BGR2GRAY)  # another tool wrote one frame grey
    folder = ss.write_session(tmp_path, frames)
    with caplog.at_level(logging.WARNING):
        tracks = _track(folder)
    assert "camera 'cam0': frame 7 is grey: colour markers cannot be seen in it (missing)" in caplog.text
    hook = tracks[tracks.marker == "hook"].set_index("frame").status
    assert hook[7] == "missing" and (hook.drop(index=7) == "ok").all()


@pytest.mark.parametrize("bits", [10, 12])
def test_colour_markers_in_sixteen_bit_frames_holding_fewer_bits(tmp_path, bits):
    """A 10- or 12-bit sensor writing its values unscaled into 16-bit PNGs (as GenICam's unpacked
    formats do): the frames are 16-64x darker than 16-bit full scale, and the dark floor of the
    colour score had hidden every marker. The data's own full scale is used: the same tracks."""
    frames, truth = ss.rig_frames(T[:12], np.random.default_rng(6))
    shift = 8 - bits  # 8-bit values -> `bits`-bit values, in uint16
    deep = [(f.astype(np.uint16) << -shift) | np.uint16(2 ** (-shift) - 1) for f in frames]
    tracks = _track(ss.write_session(tmp_path, deep))
    assert (tracks.status == "ok").all()
    assert np.linalg.norm(_uv(tracks, "hook") - truth[:, 0], axis=1).max() < 0.3
    assert np.linalg.norm(_uv(tracks, "payload") - truth[:, 1], axis=1).max() < 0.3


def test_data_full_scale_of_frames():
    assert data_full_scale(np.full((2, 2), 255, np.uint8)) == 255
    assert [data_full_scale(np.array([v], np.uint16)) for v in (200, 1000, 4095, 4096, 40000)] == \
        [255, 1023, 4095, 16383, 65535]


def test_video_source(tmp_path):
    frames, truth = ss.rig_frames(T[:12], np.random.default_rng(5), payload_bgr=(200, 60, 40))
    folder = ss.write_session(tmp_path, frames, payload_bgr=(200, 60, 40), video="cam0.mkv")
    tracks = _track(folder)
    assert (tracks.status == "ok").all()
    assert np.linalg.norm(_uv(tracks, "hook") - truth[:, 0], axis=1).max() < 0.3


def test_colour_score_is_one_on_the_marker_zero_on_grey_and_shading_invariant():
    from pipeline.track_detect import DARK_FLOOR, color_reference, color_score
    direction, rel = color_reference((40, 40, 200))
    grey = np.array([280, 140]) / 3 / 255  # the marker lit, and in shadow at half the light
    roi = np.array([[[40, 40, 200], [20, 20, 100], [128, 128, 128]],
                    [[200, 40, 40], [0, 0, 0], [60, 50, 180]]], np.uint8)
    score = color_score(roi, direction, rel)
    assert score.shape == (2, 3) and score.dtype == np.float32
    # the marker's own colour, lit and in shadow: hue and saturation score, the dark floor costs a little
    assert score[0, :2] == pytest.approx(grey / (grey + DARK_FLOOR), abs=1e-6)
    assert score[0, 2] == 0.0 and score[1, 1] == 0.0  # grey, black
    assert score[1, 0] == 0.0  # another hue
    assert 0.5 < score[1, 2] < 1.0  # a nearby, less saturated red
    # 16-bit frames and non-contiguous ROIs (crops of a frame) score the same
    assert np.allclose(color_score(roi.astype(np.uint16) * 257, direction, rel), score, atol=1e-6)
    big = np.zeros((4, 7, 3), np.uint8)
    big[1:3, 2:5] = roi
    assert np.array_equal(color_score(big[1:3, 2:5], direction, rel), score)


def _reference_blobs(score, min_area):
    """The blob finder as first written with OpenCV (connected components, a 3x3 dilation of
    the labels, numpy moments): find_blobs must give the same blobs. Wu's labelling numbers
    the components in raster order, so a pixel next to two cores goes to the same one."""
    import cv2
    from pipeline.track_detect import SATURATION, THRESHOLD
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
        (score > THRESHOLD).astype(np.uint8), 8, cv2.CV_32S, cv2.CCL_WU)
    labels = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    weights = np.minimum(score * np.float32(1.0 / SATURATION), 1.0).astype(float)
    out = []
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < min_area:
            continue
        ys, xs = np.nonzero((labels == k) & (weights > 0))
        w = weights[ys, xs]
        cx, cy = (w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()
        cov = np.cov(np.stack([xs, ys]), aweights=w, bias=True) + np.eye(2) / 12.0
        ev = np.linalg.eigvalsh(cov)
        core = score[ys, xs] > THRESHOLD
        out.append((cx, cy, w.sum(), np.sqrt(ev[1] / ev[0]), score[ys, xs][core].astype(float).mean()))
    return sorted(out)


@pytest.mark.parametrize("seed", range(6))
def test_blob_finder_equals_the_opencv_connected_components_reference(seed):
    """Discs, thin stripes, blobs touching the border and one-pixel gaps between blobs, on noise."""
    from pipeline.track_detect import find_blobs
    rng = np.random.default_rng(seed)
    h, w = rng.integers(20, 120, 2)
    yy, xx = np.mgrid[0:h, 0:w]
    score = np.clip(rng.normal(0.2, 0.25, (h, w)), 0, 1)
    for _ in range(rng.integers(1, 6)):
        cx, cy, r = rng.uniform(-5, w + 5), rng.uniform(-5, h + 5), rng.uniform(1, 12)
        score = np.maximum(score, np.clip(r + 0.5 - np.hypot(xx - cx, yy - cy), 0, 1))
    score[:, int(w * 0.6)] = 0.9  # a stripe: elongated
    score = score.astype(np.float32)
    ours = sorted((b.u - 7, b.v - 3, b.area, b.elongation, b.score) for b in find_blobs(score, (7, 3), 3.0))
    ref = _reference_blobs(score, 3.0)
    assert len(ours) == len(ref) > 0
    np.testing.assert_allclose(np.array(ours), np.array(ref), rtol=1e-9, atol=1e-9)


def test_blob_finder_on_empty_and_full_scores():
    from pipeline.track_detect import find_blobs
    assert find_blobs(np.zeros((10, 12), np.float32)) == []
    assert find_blobs(np.zeros((0, 12), np.float32)) == []
    (blob,) = find_blobs(np.ones((9, 11), np.float32), (2, 1))
    assert (blob.u, blob.v, blob.area, blob.score) == (7.0, 5.0, 99.0, 1.0)
    assert blob.elongation == pytest.approx(11 / 9)  # sqrt((120 + 1) / (80 + 1)): (n^2 - 1) / 12 + 1 / 12 per axis


def test_a_blob_seen_from_two_search_boxes_is_one_blob():
    """A box that cuts a blob moves its centroid (here 2 px): it is still that blob, kept whole, so two
    look-alike markers cannot both take it (a payload passing a deck marker once did, for good)."""
    from pipeline.track_detect import Blob
    from pipeline.track_identify import merge_blob
    whole = Blob(u=100.0, v=50.0, area=np.pi * 9.0**2, elongation=1.0, score=0.9)
    cut = Blob(u=102.0, v=50.0, area=np.pi * 6.0**2, elongation=1.4, score=0.9)
    other = Blob(u=125.0, v=50.0, area=np.pi * 4.0**2, elongation=1.0, score=0.7)
    blobs: list = []
    for b in (cut, whole, other, cut):
        merge_blob(blobs, b)
    assert blobs == [whole, other]


def test_assignment_gives_a_marker_only_blobs_of_its_size():
    """Look-alikes differ in size: a blob too large for the small marker goes to the large one,
    even where it is nearer the small one's prediction."""
    from pipeline.track_detect import Blob
    from pipeline.track_identify import assign
    blobs = [Blob(u=10.0, v=0.0, area=250.0, elongation=1.0, score=0.9)]
    predictions = {"payload": np.array([30.0, 0.0]), "deck": np.array([12.0, 0.0])}
    reach = {"payload": 40.0, "deck": 40.0}
    assert assign(["payload", "deck"], blobs, predictions, reach) == {"deck": 0}
    usable = {"payload": [True], "deck": [False]}
    assert assign(["payload", "deck"], blobs, predictions, reach, usable) == {"payload": 0}
