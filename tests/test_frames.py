"""Frame reading: PNG folders and videos, 8/16 bit, timestamps, gaps, bad frames."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import DataError
from pipeline.frames import frame_index, inter_frame_codec, open_frames
from pipeline.session import Camera


def _frames(n, dtype=np.uint8, shape=(24, 32)):
    top = 255 if dtype == np.uint8 else 65535
    return [np.full(shape, (k * 7) % top, dtype) for k in range(n)]


def _png_camera(folder: Path, images, counters, timestamps=None) -> Camera:
    folder.mkdir(parents=True, exist_ok=True)
    for c, img in zip(counters, images):
        cv2.imwrite(str(folder / f"frame_{c:06d}.png"), img)
    ts = None
    if timestamps is not None:
        ts = folder / "timestamps.csv"
        ts.write_text("frame,t_s\n" + "".join(f"{c},{t}\n" for c, t in zip(counters, timestamps)))
    return Camera(name="cam0", source=folder, timestamps=ts)


def test_png_counters_and_default_times(tmp_path, caplog):
    cam = _png_camera(tmp_path / "cam0", _frames(4), [0, 1, 3, 4])  # frame 2 dropped
    with caplog.at_level(logging.INFO):
        frames = list(open_frames(cam, 0.05))
    assert "camera 'cam0': 1 frame counter(s) missing between 0 and 4: dropped frames" in caplog.text
    assert [f.counter for f in frames] == [0, 1, 3, 4]
    np.testing.assert_allclose([f.t_s for f in frames], [0.0, 0.05, 0.15, 0.20])  # a gap, not a shift
    assert all(f.error is None for f in frames)
    assert frames[2].image[0, 0] == 14  # the third file written, whatever its counter


def test_png_names_with_any_digit_count_and_upper_case(tmp_path):
    """frame_NNNNNN.png: the counter is the digits, however many; .PNG is a PNG too."""
    folder = tmp_path / "cam0"
    folder.mkdir()
    for name, img in zip(["frame_0000007.PNG", "frame_12.png", "frame_1234567.png"], _frames(3)):
        cv2.imwrite(str(folder / name), img)
    (folder / "frame_notes.png").write_text("not a frame")
    cam = Camera(name="cam0", source=folder, timestamps=None)
    assert frame_index(cam, 0.1)["frame"].tolist() == [7, 12, 1234567]
    assert [f.image[0, 0] for f in open_frames(cam, 0.1)] == [0, 7, 14]


def test_png_timestamps_and_sixteen_bit_kept(tmp_path):
    cam = _png_camera(tmp_path / "cam0", _frames(3, np.uint16), [5, 6, 8], [1.001, 1.034, 1.101])
    source = open_frames(cam, 0.03)
    frames = list(source)
    np.testing.assert_allclose([f.t_s for f in frames], [1.001, 1.034, 1.101])
    assert frames[1].image.dtype == np.uint16 and frames[1].image[0, 0] == 7
    assert len(source) == 3 and source.image_size == (32, 24)
    index = frame_index(cam, 0.03)
    assert index["frame"].tolist() == [5, 6, 8]


@pytest.mark.parametrize("workers", [0, 2])  # decoded in the consumer's thread, or ahead on two threads
def test_bad_frames_reported_not_raised(tmp_path, caplog, workers):
    cam = _png_camera(tmp_path / "cam0", _frames(5), range(5))
    (tmp_path / "cam0" / "frame_000001.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    data = (tmp_path / "cam0" / "frame_000002.png").read_bytes()
    (tmp_path / "cam0" / "frame_000002.png").write_bytes(data[: len(data) // 2])  # truncated
    cv2.imwrite(str(tmp_path / "cam0" / "frame_000003.png"), np.zeros((10, 10), np.uint8))  # wrong size
    with caplog.at_level(logging.WARNING):
        frames = list(open_frames(cam, 0.1, workers=workers))
    assert [f.counter for f in frames] == [0, 1, 2, 3, 4]
    assert [f.image is None for f in frames] == [False, True, True, True, False]
    assert "size 10x10" in frames[3].error
    for k in (1, 2, 3):
        assert f"frame {k}:" in caplog.text
    assert frames[4].image.shape == (24, 32)


def test_expected_size_from_calibration(tmp_path):
    cam = _png_camera(tmp_path / "cam0", _frames(2), range(2))
    frames = list(open_frames(cam, 0.1, image_size=(64, 48)))
    assert all(f.image is None and "differs from 64x48" in f.error for f in frames)


@pytest.mark.parametrize("colour", [False, True])
def test_video_grey_and_colour_with_timestamps(tmp_path, colour):
    path = tmp_path / "cam1.avi"
    images = [np.full((24, 32), 10 * k, np.uint8) for k in range(6)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (32, 24), colour)
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if colour else img)
    writer.release()
    ts = tmp_path / "cam1_timestamps.csv"
    ts.write_text("frame,t_s\n10,0.5\n11,0.53\n13,0.6\n14,0.63\n15,0.66\n16,0.7\n")
    cam = Camera(name="cam1", source=path, timestamps=ts)
    frames = list(open_frames(cam, 0.03))
    assert [f.counter for f in frames] == [10, 11, 13, 14, 15, 16]  # decoded frame i <-> row i
    assert frames[2].t_s == pytest.approx(0.6)
    assert frames[3].image.ndim == (3 if colour else 2)
    assert int(frames[3].image.ravel()[0]) == 30  # lossless FFV1


def test_video_shorter_than_its_timestamps(tmp_path, caplog):
    path = tmp_path / "cam1.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (32, 24), False)
    for k in range(3):
        writer.write(np.full((24, 32), k, np.uint8))
    writer.release()
    cam = Camera(name="cam1", source=path, timestamps=None)
    assert len(frame_index(cam, 0.1)) == 3
    ts = tmp_path / "ts.csv"
    ts.write_text("frame,t_s\n0,0\n1,0.1\n2,0.2\n3,0.3\n")
    with caplog.at_level(logging.WARNING):
        frames = list(open_frames(Camera(name="cam1", source=path, timestamps=ts), 0.1))
    assert [f.image is None for f in frames] == [False, False, False, True]
    assert "ends before frame 3" in caplog.text
    ts.write_text("frame,t_s\n0,0\n1,0.1\n")  # and longer than them: the two listed, a warning
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        frames = list(open_frames(Camera(name="cam1", source=path, timestamps=ts), 0.1))
    assert [f.counter for f in frames] == [0, 1]
    assert "more frames than the 2 its index lists (timestamps file)" in caplog.text


def test_unusable_sources_are_data_errors(tmp_path):
    with pytest.raises(DataError, match=r"nothing.mkv: not found \(its \[\[camera\]\] source"):
        open_frames(Camera(name="c", source=tmp_path / "nothing.mkv", timestamps=None), 0.1)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DataError, match="neither a frame folder nor a video"):
        open_frames(Camera(name="c", source=tmp_path / "notes.txt", timestamps=None), 0.1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no frame_NNNNNN.png"):
        open_frames(Camera(name="c", source=tmp_path / "empty", timestamps=None), 0.1)
    (tmp_path / "empty" / "frame_000000.jpg").write_bytes(b"")  # another tool's JPEG folder: say what was found
    with pytest.raises(DataError, match=r"no frame_NNNNNN.png files \(found frame_\* files with .jpg"):
        open_frames(Camera(name="c", source=tmp_path / "empty", timestamps=None), 0.1)
    cam = _png_camera(tmp_path / "cam0", _frames(1), [0])
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,time\n0,0\n")
    with pytest.raises(DataError, match="bad.csv: missing column 't_s'"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)
    bad.write_text("frame,t_s\n0,0.0\n1,xx\n")  # another tool's placeholder: named by its line, not a crash
    with pytest.raises(DataError, match="bad.csv: line 3: 't_s' is 'xx', not a number"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)
    bad.write_text("frame,t_s\n0,0.0\n1,\n")
    with pytest.raises(DataError, match="bad.csv: line 3: 't_s' is empty"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)
    bad.write_text("frame,t_s\n0,0.0\n1.5,0.03\n")
    with pytest.raises(DataError, match="bad.csv: line 3: 'frame' is 1.5, not an integer"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)
    bad.write_text("frame,t_s\n0,0.0\n1,0.03\n1,0.06\n")  # a repeated counter: the line that repeats it
    with pytest.raises(DataError, match="bad.csv: line 4: 'frame' 1 does not increase on line 3's 1"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)
    bad.write_text("frame,t_s\n0,0.0\n1,0.06\n2,0.03\n")  # two frames' times swapped
    with pytest.raises(DataError, match="bad.csv: 't_s' must increase with 'frame': frame 2 at 0.03 s"):
        open_frames(Camera(name="c", source=cam.source, timestamps=bad), 0.1)


@pytest.mark.parametrize("fourcc, name, subsampled, predicted", [("mp4v", "v.mp4", True, True),
                                                                 ("MJPG", "v.avi", True, False),
                                                                 ("FFV1", "v.mkv", False, False)])
def test_chroma_subsampling_and_frame_prediction_of_video_sources(tmp_path, fourcc, name, subsampled, predicted):
    """4:2:0 video (mp4v, MJPG) has half-resolution colour: the tracker centres by silhouette there.
    mp4v predicts frames from earlier ones (its centres lag: the report cautions); MJPG, FFV1 do not."""
    path = tmp_path / name
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30, (32, 24), True)
    for img in _frames(3, shape=(24, 32, 3)):
        writer.write(img)
    writer.release()
    camera = Camera(name="cam0", source=path, timestamps=None)
    assert open_frames(camera, 0.03).chroma_subsampled is subsampled
    assert (inter_frame_codec(camera) is not None) is predicted
    png = _png_camera(tmp_path / "png", _frames(2), [0, 1])
    assert open_frames(png, 0.03).chroma_subsampled is False and inter_frame_codec(png) is None


def test_timestamps_header_with_spaces_and_other_columns(tmp_path):
    """'t_s, frame, exposure_s' as a spreadsheet writes it: read; a missing column lists what is there."""
    cam = _png_camera(tmp_path / "cam0", _frames(3), [0, 1, 2])
    ts = tmp_path / "cam0" / "times.csv"
    ts.write_text("t_s, frame, exposure_s\n0.0, 0, 0.004\n0.031, 1, 0.004\n0.062, 2, 0.004\n")
    cam = Camera(**{**cam.__dict__, "timestamps": ts})
    assert frame_index(cam, 0.03)["t_s"].tolist() == [0.0, 0.031, 0.062]
    ts.write_text("time, frame\n0.0, 0\n")
    with pytest.raises(DataError, match=r"times\.csv: missing column 't_s' \(have: time, frame\)"):
        frame_index(cam, 0.03)
