"""The recording read back with rerun.chunk.RrdReader: series values, blueprint, frames, overlays."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from rerun.chunk import RrdReader

from fake_results import IMAGE_SIZE, N_FRAMES, SIM_OFFSET_DEG, true_angles, write_results, write_session
from pipeline.rerun_log import camera_entity, view_recording, write_recording
from pipeline.session import load_session


def _series(path) -> dict[str, tuple[np.ndarray, list]]:
    """{entity: (time s (N,), values per row)} of every non-static chunk, sorted by time."""
    out: dict[str, list] = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.is_static:
            continue
        rb = c.to_record_batch()
        names = rb.schema.names
        value_col = next((n for n in names if n.endswith(("scalars", "positions", "blob", "buffer"))), None)
        if value_col is None or "time" not in names:
            continue
        t = rb.column("time").to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
        out.setdefault(c.entity_path, []).append((t, rb.column(value_col).to_pylist()))
    merged = {}
    for entity, parts in out.items():
        t = np.concatenate([p[0] for p in parts])
        v = [x for p in parts for x in p[1]]
        order = np.argsort(t, kind="stable")
        merged[entity] = (t[order], [v[i] for i in order])
    return merged


@pytest.fixture(scope="module")
def double_recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    session = load_session(write_session(root / "session"))
    results = write_results(root / "session" / "results")
    path = results / "recording.rrd"
    write_recording(session, results, path)
    return session, results, path


def test_fig11_panels_hold_the_measured_band_and_simulated_values(double_recording):
    _, results, path = double_recording
    series = _series(path)
    angles = pd.read_csv(results / "angles.csv")
    t = angles["t_s"].to_numpy()
    for i, a in enumerate(("theta1", "psi1", "theta2", "psi2")):
        y, s = angles[f"{a}_deg"].to_numpy(), angles[f"{a}_std_deg"].to_numpy()
        for suffix, expected in (("measured", y), ("measured_plus_std", y + s), ("measured_minus_std", y - s),
                                 ("simulated", true_angles(t)[:, i] + SIM_OFFSET_DEG[i])):
            ts, v = series[f"/plots/{a}/{suffix}"]
            np.testing.assert_allclose(ts, t, atol=1e-9)
            np.testing.assert_allclose(np.concatenate(v), expected, atol=1e-9)
        _, r = series[f"/plots/residuals/{a}"]
        # the bridged row (k = 10) is not a measurement, so it has no residual
        assert len(r) == N_FRAMES - 1
        np.testing.assert_allclose(np.concatenate(r), -SIM_OFFSET_DEG[i], atol=1e-9)
    _, roll = series["/plots/platform/roll"]
    np.testing.assert_allclose(np.concatenate(roll), 2 * np.sin(t), atol=1e-9)


def test_blueprint_has_the_panels_cameras_and_3d_views(double_recording):
    _, _, path = double_recording
    reader = RrdReader(str(path))
    assert len(reader.blueprints()) == 1
    views = {}
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origin = rb.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views[origin] = rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
    origins = set(views)
    expected = {"/plots/theta1", "/plots/theta2", "/plots/psi1", "/plots/psi2", "/plots/platform",
                "/plots/residuals", "/cameras/cam0", "/cameras/cam1", "/world/measured", "/world/simulated"}
    assert expected <= origins
    assert [views[f"/plots/{a}"] for a in ("theta1", "theta2", "psi1", "psi2")] == ["TimeSeries"] * 4
    assert views["/cameras/cam0"] == "2D" and views["/world/simulated"] == "3D"


def test_frames_are_downscaled_jpegs_with_projected_overlays(tmp_path, double_recording):
    session, results, _ = double_recording
    path = tmp_path / "small.rrd"
    write_recording(session, results, path, max_width=160)
    series = _series(path)
    t, blobs = series["/cameras/cam0/image"]
    assert len(blobs) == N_FRAMES
    img = cv2.imdecode(np.frombuffer(bytes(blobs[3][0]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape[:2] == (IMAGE_SIZE[1] // 2, IMAGE_SIZE[0] // 2)
    # detected markers (tracks.csv, scaled by 1/2) and the estimate projected from angles.csv agree,
    # because the fake tracks are exact projections of the fake angles
    _, det = series["/cameras/cam0/detected"]
    _, est = series["/cameras/cam0/estimate"]
    tracks = pd.read_csv(results / "tracks.csv")
    hook = tracks[(tracks.camera == "cam0") & (tracks.marker == "hook") & (tracks.frame == 3)]
    np.testing.assert_allclose(det[3][0], hook[["u_px", "v_px"]].to_numpy()[0] / 2, atol=1e-6)
    np.testing.assert_allclose(est[3][1], det[3][0], atol=1e-3)  # estimate row: A, hook, payload


def test_frame_budget_sets_a_stride(tmp_path, double_recording):
    session, results, _ = double_recording
    path = tmp_path / "budget.rrd"
    write_recording(session, results, path, budget_mb=1e-4)  # 100 bytes: one frame in N kept
    _, blobs = _series(path)["/cameras/cam0/image"]
    assert 1 <= len(blobs) < N_FRAMES / 4


def test_a_corrupt_frame_is_not_warned_of_twice(tmp_path, caplog):
    """The track stage warns of a corrupt frame; the recording, reading the frames again, says it at INFO."""
    import logging
    session = load_session(write_session(tmp_path / "s", double=False, with_log=False))
    results = write_results(tmp_path / "s" / "results", double=False, with_fit=False, with_log=False)
    (tmp_path / "s" / "cam0" / "frame_000004.png").write_bytes(b"not a png")
    with caplog.at_level(logging.INFO):
        write_recording(session, results, results / "recording.rrd")
    frames = [r for r in caplog.records if r.name == "pipeline.frames"]
    assert any("recording: camera 'cam0': frame 4" in r.getMessage() for r in frames)
    assert all(r.levelno == logging.INFO for r in frames)


def test_single_pendulum_without_fit(tmp_path):
    session = load_session(write_session(tmp_path / "s", double=False, with_log=False))
    results = write_results(tmp_path / "s" / "results", double=False, with_fit=False, with_log=False)
    path = results / "recording.rrd"
    write_recording(session, results, path)
    series = _series(path)
    assert "/plots/theta1/measured" in series and "/plots/psi1/measured" in series
    assert not any(e.startswith(("/plots/theta2", "/plots/psi2", "/world/simulated")) or e.endswith("simulated")
                   for e in series)
    _, hook = series["/world/measured/hook"]
    assert len(hook) == N_FRAMES
    assert not list(tmp_path.glob("s/results/.recording.rrd.*"))  # no temp file left behind


def test_view_without_display_says_what_to_run(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert view_recording(tmp_path) != 0  # no recording at all
    (tmp_path / "recording.rrd").write_bytes(b"")
    caplog.clear()
    assert view_recording(tmp_path) == 1
    assert "rerun " + str(tmp_path / "recording.rrd") in caplog.text


def test_camera_names_with_spaces_and_slashes_are_one_entity_each():
    """A camera's name is escaped in its entity path (sweep 5: "left/cam0" and "right " split entities
    and made Rerun warn); a plain name is unchanged."""
    assert camera_entity("cam0") == "/cameras/cam0"
    assert camera_entity("left/cam0") == "/cameras/left\\/cam0"  # one part, its slash escaped
    assert camera_entity("right ") == "/cameras/right\\ "
