"""Reconstruction on synthetic tracks: accuracy, honest std, gaps, outliers, asynchronous cameras."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pandas as pd
import pytest

from pipeline.platform_log import read_platform_log
from pipeline.reconstruct import (CODEC_ERROR_OVER_FILTER_STD, CODEC_STD_COLUMNS, COLUMNS, FILTER_STD_COLUMNS,
                                  PART_STD_COLUMNS, SLOW_STD_COLUMNS, STD_COLUMNS, reconstruct)
from pipeline.reconstruct_std import perturbed_calibrations
from reconstruct_fixtures import (FRONT, HOOK_REST, LEVEL, OBLIQUE, SIDE, SynthConfig, angle_errors, look_at_camera, make_session,
                                  platform_log_frame, suspension_truth, synth_tracks, with_stated_uncertainty)

STD_COLS = [c for c in COLUMNS if c.endswith("_std_deg")]


def reconstruct_exact(*args, **kwargs):
    """reconstruct with the fixtures' exact calibrations: their uncertainty is zero, so no calibration std."""
    return reconstruct(*args, calibration_std=False, **kwargs)


def two_cameras():
    return {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}


def check_honest(rec, truth, n_angles=4):
    """std rms within 1/2..2 of the RMSE and ~95 % of errors inside 2 std, per angle."""
    err = angle_errors(rec.angles, truth)[:, :n_angles]
    std = rec.angles[STD_COLS].to_numpy()[: len(err), :n_angles]
    rmse = np.sqrt(np.mean(err**2, axis=0))
    ratio = np.sqrt(np.mean(std**2, axis=0)) / rmse
    inside = np.mean(np.abs(err) <= 2 * std, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert np.all(inside > 0.90), inside
    return rmse


@pytest.fixture(scope="module")
def two_camera_run(tmp_path_factory):
    """Double pendulum, two colour cameras, cam1 13 ms behind cam0, 1 % outliers and drops."""
    session = make_session(tmp_path_factory.mktemp("two") / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=15.0, sigma_px=0.3, cam_offsets_s={"cam1": 0.013})
    tracks, truth, n_out = synth_tracks(session, cals, cfg)
    return reconstruct_exact(session, tracks, cals), truth, n_out, tracks


def test_two_cameras_accuracy_and_contract_columns(two_camera_run):
    rec, truth, _, tracks = two_camera_run
    assert list(rec.angles.columns) == COLUMNS
    assert len(rec.angles) == tracks["frame"].max() - tracks["frame"].min() + 1
    np.testing.assert_allclose(rec.angles["t_s"], np.arange(len(rec.angles)) * 0.03)
    assert np.isfinite(rec.angles[COLUMNS[1:9]].to_numpy()).all(axis=1).mean() >= 0.99
    rmse = check_honest(rec, truth)
    assert np.all(rmse <= 0.1), rmse


def test_wide_swing_starts_on_the_branch_the_other_camera_sees(tmp_path):
    """Swings up to 36 deg: the first camera's ray meets the hook's sphere twice in plausible places,
    and the lower one is wrong at the start; the other camera's pixels of that moment pick the branch
    (a 30-deg sweep session started 69 deg off, and stayed 0.3 s until a restart)."""
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=3.0, sigma_px=0.1, outlier_rate=0.0, drop_rate=0.0, swing_scale=3.0)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    rec = reconstruct_exact(session, tracks, cals)
    err = angle_errors(rec.angles, truth)
    assert np.abs(err[:10]).max() < 0.5, err[:10]
    assert rec.info["n_reinit"] == 0


def test_outliers_are_gated_and_counted(two_camera_run):
    rec, _, n_out, _ = two_camera_run
    # the 8-30 px outliers are far outside the gate; a few good markers may be gated too
    assert n_out * 0.9 <= rec.info["n_gated"] <= n_out + 10


def test_world_arrays_keep_cable_lengths(two_camera_run):
    rec = two_camera_run[0]
    np.testing.assert_allclose(np.linalg.norm(rec.M - rec.A, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rec.K - rec.M, axis=1), 0.5, atol=1e-12)
    assert rec.state.shape == (len(rec.angles), rec.layout.n)
    np.testing.assert_array_equal(rec.aligned[["roll_deg", "pitch_deg"]].to_numpy(), 0.0)  # no log: level


def test_one_grey_camera(tmp_path):
    session = make_session(tmp_path / "s", cameras=("cam0",))
    cals = {"cam0": look_at_camera("cam0", OBLIQUE)}
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=15.0, sigma_px=0.3, seed=3))
    rec = reconstruct_exact(session, tracks, cals)
    rmse = check_honest(rec, truth)
    assert np.all(rmse <= 0.3), rmse


def test_single_camera_nearly_level_degrades_gracefully(tmp_path):
    """11 deg above the hook, psi1 is nearly along the line of sight: a wider but honest std, no divergence."""
    session = make_session(tmp_path / "s", cameras=("cam0",), double=False)
    cals = {"cam0": look_at_camera("cam0", LEVEL, target=HOOK_REST)}
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=12.0, sigma_px=0.3, outlier_rate=0.0,
                                                               seed=19))
    rec = reconstruct_exact(session, tracks, cals)
    err = angle_errors(rec.angles, truth)[:, :2]
    std = rec.angles[["theta1_std_deg", "psi1_std_deg"]].to_numpy()[: len(err)]
    rmse, std_rms = np.sqrt(np.mean(err**2, axis=0)), np.sqrt(np.mean(std**2, axis=0))
    assert rmse[0] <= 0.1 and rmse[1] <= 1.0, rmse  # theta1 is in the image plane, psi1 nearly depth
    # cautious, never overconfident: the std spikes where the line of sight grazes the hook's sphere
    assert np.all((std_rms / rmse > 0.5) & (std_rms / rmse < 4.0)), std_rms / rmse
    assert np.all(np.mean(np.abs(err) <= 2 * std, axis=0) > 0.9)
    assert rec.info["n_reinit"] <= 1 and rec.info["n_bridged"] == 0
    assert np.median(std[:, 1]) > 2 * np.median(std[:, 0])  # the filter knows which angle it cannot see well
    assert 0.05 < rec.info["lone_grazing_share"] < 0.5  # and a warning names the grazing line of sight


def test_a_payload_back_before_the_hook_after_a_gap_waits_for_the_hook_to_restart(tmp_path):
    """After 0.7 s with nothing seen the filter restarts from the pixels, which needs the hook's ray; here the
    payload comes back 0.2 s before the hook (an outside check's occlusion crashed with "0 is not in list")."""
    session = make_session(tmp_path / "s")
    cfg = SynthConfig(duration_s=8.0, gap_s=(4.0, 4.7), outlier_rate=0.0, drop_rate=0.0, seed=6)
    tracks, truth, _ = synth_tracks(session, two_cameras(), cfg)
    hook_late = (tracks["marker"] == "hook") & tracks["t_s"].between(4.7, 4.9)
    tracks.loc[hook_late, "status"] = "missing"
    rec = reconstruct_exact(session, tracks, two_cameras())
    err = angle_errors(rec.angles, truth)
    t = rec.angles["t_s"].to_numpy()[: len(err)]
    assert rec.info["n_reinit"] >= 1
    assert np.abs(err[t > 5.2]).max() < 0.2  # back on the swing once the hook is seen again


def test_gap_is_bridged_with_growing_std(tmp_path):
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=10.0, gap_s=(4.0, 4.6), outlier_rate=0.0, drop_rate=0.0, seed=5)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    rec = reconstruct_exact(session, tracks, cals)
    t = rec.angles["t_s"].to_numpy()
    in_gap = (t > 4.0 + 1e-9) & (t < 4.6 - 1e-9)
    assert (rec.angles.loc[in_gap, "status"] == "bridged").all()
    assert (rec.angles.loc[~in_gap, "status"] == "measured").all()
    std = rec.angles["theta1_std_deg"].to_numpy()
    mid = np.argmin(np.abs(t - 4.3))
    assert std[mid] > 3 * np.median(std[~in_gap])  # the uncertainty grows toward the gap's middle
    assert std[mid] > std[np.argmin(np.abs(t - 4.1))]
    err = angle_errors(rec.angles, truth)
    assert np.all(np.abs(err[in_gap]) <= 3 * rec.angles[STD_COLS].to_numpy()[in_gap] + 1e-6)


def test_a_payload_hidden_too_long_is_left_empty_and_a_short_hide_bridged(tmp_path, caplog):
    """The payload hidden from both cameras while the hook passes (an outside check: 1 s hidden ran theta2 to
    113 deg with a std of 1.5, and its return was gated). Beyond one fastest swing period (0.88 s for L1 = 1,
    L2 = 0.5 m) its angles are left empty; a 0.5 s hide is bridged within its std, and the frames after
    either return are measured again at once (the marker's own gap restarts the filter on its return)."""
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=10.0, outlier_rate=0.0, drop_rate=0.0,
                                                               seed=5))
    t_row = tracks["t_s"].to_numpy()
    payload = tracks["marker"] == "load"  # the fixture's payload marker
    hidden = payload & (((t_row >= 3.0) & (t_row < 4.2)) | ((t_row >= 6.0) & (t_row < 6.5)))
    with caplog.at_level(logging.WARNING):
        rec = reconstruct_exact(session, tracks[~hidden], cals)
    t = rec.angles["t_s"].to_numpy()
    err, std = angle_errors(rec.angles, truth), rec.angles[STD_COLS].to_numpy()[: len(truth)]
    long, short, after = (t >= 3.0) & (t < 4.2), (t >= 6.0) & (t < 6.5), (t >= 4.2) & (t < 4.5)
    assert np.isnan(err[long[: len(err)]][:, 2:]).all() and np.isfinite(err[long[: len(err)]][:, :2]).all()
    assert "the payload was seen by no camera for more than 0.88 s" in caplog.text
    for rows in (short, after):
        rows = rows[: len(err)]
        assert np.isfinite(err[rows]).all() and np.all(np.abs(err[rows]) <= 3 * std[rows] + 1e-6)
    assert (rec.angles["status"] == "measured").all()  # the hook was seen throughout


def test_a_refined_pose_takes_the_refinements_covariance_with_the_other_cameras():
    """A pose the refine stage moved carries its own covariance, shared with the other cameras (their common
    rotation about A is one error): the joint covariance takes it instead of the world board's."""
    from pipeline.reconstruct_std import joint_parameter_cov
    cals = two_cameras()
    pose, cross = np.diag(np.r_[np.full(3, 1e-8), np.full(3, 1e-6)]), np.full((6, 15), 1e-9)
    refinement = {"applied": True, "pose_cov": pose.tolist(), "pose_intrinsics_cov": np.zeros((6, 9)).tolist(),
                  "cross_cov": {"cam1": cross.tolist()}}
    cals["cam0"] = dataclasses.replace(cals["cam0"], rms_px=0.2, extra={"refinement": refinement, "quality": {
        "extrinsics_rms_px": 0.1, "std": {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5}}})
    S = joint_parameter_cov(cals, {"cam0": np.zeros((54, 3)), "cam1": None})  # the board's corners are not read
    np.testing.assert_array_equal(S[:6, :6], pose)
    np.testing.assert_array_equal(S[:6, 15:], cross)
    np.testing.assert_array_equal(S[15:, :6], cross.T)
    np.testing.assert_allclose(np.diag(S)[6:10], [1.0, 1.0, 0.25, 0.25])
    unapplied = dataclasses.replace(cals["cam0"], extra={**cals["cam0"].extra, "refinement": {**refinement,
                                                                                              "applied": False}})
    assert not joint_parameter_cov({"cam0": unapplied, "cam1": cals["cam1"]}, {"cam0": None, "cam1": None})[:6, 15:].any()


def test_single_pendulum_has_nan_payload_angles(tmp_path):
    session = make_session(tmp_path / "s", double=False)
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=8.0, seed=7))
    rec = reconstruct_exact(session, tracks, cals)
    assert list(rec.angles.columns) == COLUMNS
    for c in ("theta2_deg", "psi2_deg", "theta2_std_deg", "psi2_std_deg"):
        assert rec.angles[c].isna().all()
    assert np.isnan(rec.K).all()
    rmse = check_honest(rec, truth, n_angles=2)
    assert np.all(rmse <= 0.1), rmse


def test_moving_platform_from_log_and_alignment(tmp_path):
    """A(t) from platform.csv through the alignment; the angles are relative to gravity."""
    offset = 3.25
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=10.0, platform_offset_s=offset, seed=11)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    platform_log_frame(10.0, offset).to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    rec = reconstruct_exact(session, tracks, cals, plog, {"offset_s": offset, "drift_ppm": 0.0, "method": "manual"})
    rmse = check_honest(rec, truth)
    assert np.all(rmse <= 0.1), rmse
    np.testing.assert_allclose(rec.A, suspension_truth(rec.t_s, cfg), atol=1e-6)
    roll_true = 9.0 * np.sin(2 * np.pi * (rec.t_s + offset) / 14.8)
    np.testing.assert_allclose(rec.aligned["roll_deg"], roll_true, atol=1e-3)
    # without the log, A would be taken as fixed: the same tracks then give much worse angles
    bad = reconstruct_exact(session, tracks, cals, plog, {"offset_s": None, "drift_ppm": None, "method": "none"})
    assert np.sqrt(np.mean(angle_errors(bad.angles, truth)[:, 0] ** 2)) > 5 * rmse[0]


def test_clock_std_is_the_angles_response_to_a_clock_error(tmp_path):
    """The timing std (angles.csv *_std_timing_deg) is |dq/dt| times the alignment's clock std:
    reconstructing the same tracks with the offset moved by 2 ms moves each angle by about
    std_timing * 2 ms / clock std, frame by frame; with a drift std it grows away from t_mid."""
    offset, shift = 3.25, 0.002
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, _, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, platform_offset_s=offset, seed=13))
    platform_log_frame(6.0, offset).to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    clock = {"method": "auto", "offset_s": offset, "drift_ppm": 0.0, "offset_std_s": 0.001, "drift_std_ppm": 0.0,
             "offset_std_mid_s": 0.001, "t_mid_s": 3.0}
    rec = reconstruct_exact(session, tracks, cals, plog, clock)
    moved = reconstruct_exact(session, tracks, cals, plog, {**clock, "offset_s": offset + shift})
    cols = ["theta1_deg", "psi1_deg"]
    change = np.abs(moved.angles[cols].to_numpy() - rec.angles[cols].to_numpy())
    predicted = rec.angles[["theta1_std_timing_deg", "psi1_std_timing_deg"]].to_numpy() * shift / 0.001
    inner = slice(30, -30)  # the smoother's ends follow the last pixels less closely
    assert np.median(predicted[inner]) > 0.005  # the platform moves A by ~0.3 mm per 2 ms here
    np.testing.assert_allclose(np.median(change[inner], axis=0), np.median(predicted[inner], axis=0), rtol=0.25)
    drifting = reconstruct_exact(session, tracks, cals, plog, {**clock, "offset_std_mid_s": 0.0, "drift_std_ppm": 100.0})
    timing = drifting.angles["theta1_std_timing_deg"].to_numpy()
    assert timing[np.argmin(np.abs(drifting.t_s - 3.0))] < 1e-9 < timing[5]
    assert np.allclose(reconstruct_exact(session, tracks, cals, plog, {**clock, "method": "manual",
                       "offset_std_mid_s": 0.0, "offset_std_s": 0.0}).angles["theta1_std_timing_deg"], 0.0)


def test_log_noise_std_covers_what_the_log_noise_does_to_the_angles(tmp_path):
    """A 10 Hz log (not smoothed: slower than 4x the camera) with 0.02 deg of white noise on roll and
    pitch: its noise is measured from the log itself, and the angles' *_std_log_deg covers what that
    noise moves them by (the same tracks through the clean log): measured 0.023 deg of noise, angle
    changes 0.037 / 0.039 deg rms against std_log 0.048 / 0.047 (the smoother keeps nearly all of a
    noise that lasts four frames)."""
    offset = 3.25
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, _, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, platform_offset_s=offset, seed=13))
    clean = platform_log_frame(6.0, offset).iloc[::10]
    noisy = clean.assign(**{c: clean[c] + np.random.default_rng(5).normal(0.0, 0.02, len(clean))
                            for c in ("roll_deg", "pitch_deg")})
    clock = {"method": "manual", "offset_s": offset, "drift_ppm": 0.0}
    recs = []
    for name, frame in (("clean", clean), ("noisy", noisy)):
        frame.to_csv(tmp_path / f"{name}.csv", index=False)
        recs.append(reconstruct_exact(session, tracks, cals, read_platform_log(tmp_path / f"{name}.csv"), clock))
    noise = np.degrees(read_platform_log(tmp_path / "noisy.csv").noise_as_camera_sees_it(session.frame_interval_s)[0])
    assert noise[:2] == pytest.approx([0.02, 0.02], rel=0.3) and noise[2:].max() == 0.0
    cols = ["theta1_deg", "psi1_deg"]
    change = np.sqrt(np.mean((recs[1].angles[cols].to_numpy() - recs[0].angles[cols].to_numpy()) ** 2, axis=0))
    std_log = np.sqrt(np.mean(recs[1].angles[["theta1_std_log_deg", "psi1_std_log_deg"]].to_numpy() ** 2, axis=0))
    assert np.all(change > 0.002) and np.all((std_log > change) & (std_log < 3 * change)), (change, std_log)


def test_frames_beyond_the_platform_log_are_left_empty(tmp_path):
    """A log ending at 9.3 s of a 10 s record: there A(t) is unknown, so the angles are NaN and
    bridged, and the covered part keeps its accuracy (the pixels beyond do not pull it)."""
    offset = 3.25
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=10.0, platform_offset_s=offset, seed=11)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    frame = platform_log_frame(10.0, offset)
    frame[frame["t_s"] <= offset + 9.3].to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    rec = reconstruct_exact(session, tracks, cals, plog, {"offset_s": offset, "drift_ppm": 0.0, "method": "manual"})
    beyond = rec.angles["t_s"].to_numpy() > plog.t_s[-1] - offset
    assert 22 <= beyond.sum() <= 24  # 0.7 s of 0.03 s frames
    assert rec.angles.loc[beyond, [c for c in COLUMNS if c.endswith("_deg")]].isna().all().all()
    assert (rec.angles.loc[beyond, "status"] == "bridged").all()
    assert rec.aligned.loc[beyond, "roll_deg"].isna().all()
    err = angle_errors(rec.angles, truth)[~beyond[: len(truth)]]
    assert np.all(np.sqrt(np.mean(err ** 2, axis=0)) <= 0.1)


@pytest.mark.parametrize("fast", [False, True])
def test_frames_in_a_log_gap_are_kept_only_where_its_fill_can_be_trusted(tmp_path, caplog, fast):
    """0.6 s missing from a 200 Hz log at 5 s. In a swell the cubic fill is trusted: the gap's frames are
    measured, as the full log would give them. At the pendulums' own periods (sweep 7) it is not: tried on the log
    beside the gap it strays by tenths of a degree, so the gap's frames are left empty (NaN,
    bridged) instead of measured from a guessed A(t), and the rest keeps its accuracy."""
    offset = 3.25
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    cfg = SynthConfig(duration_s=10.0, platform_offset_s=offset, fast_platform=fast, seed=11)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    frame = platform_log_frame(10.0, offset, fast, rate_hz=200.0)  # smoothed as the camera sees it
    gap = (offset + 5.0, offset + 5.6)
    frame[(frame["t_s"] < gap[0]) | (frame["t_s"] > gap[1])].to_csv(tmp_path / "platform.csv", index=False)
    with caplog.at_level(logging.WARNING):
        plog = read_platform_log(tmp_path / "platform.csv")
        rec = reconstruct_exact(session, tracks, cals, plog, {"offset_s": offset, "drift_ppm": 0.0, "method": "manual"})
    t = rec.angles["t_s"].to_numpy()[: len(truth)]
    in_gap = (t + offset > plog.gaps[0].start) & (t + offset < plog.gaps[0].end)
    assert in_gap.sum() == 20  # 0.605 s between the samples either side, 0.03 s frames
    assert ("is not to be trusted" in caplog.text) == fast
    assert (rec.angles["status"].to_numpy()[: len(truth)][in_gap] == ("bridged" if fast else "measured")).all()
    err = angle_errors(rec.angles, truth)
    assert np.isnan(err[in_gap]).all() == fast
    assert np.all(np.sqrt(np.nanmean(err[~in_gap] ** 2, axis=0)) <= 0.1)
    # beside an untrusted gap the smoothed log still holds its fill (3 sigma) and the spline rings:
    # left out too (before: theta1 / psi1 7.5 / 19 std off at the first frame after the gap)
    std = rec.angles[STD_COLS].to_numpy()[: len(truth)]
    assert np.nanmax(np.abs(err) / std) < 4.0 and np.isnan(err).any(axis=1).sum() == (24 if fast else 0)
    if not fast:
        full = platform_log_frame(10.0, offset, fast, rate_hz=200.0)
        full.to_csv(tmp_path / "full.csv", index=False)
        ref = reconstruct_exact(session, tracks, cals, read_platform_log(tmp_path / "full.csv"),
                                {"offset_s": offset, "drift_ppm": 0.0, "method": "manual"})
        assert np.abs(err[in_gap] - angle_errors(ref.angles, truth)[in_gap]).max() < 0.005


def test_grid_follows_the_clock_when_counters_start_elsewhere(tmp_path):
    """Counters from 1000 (cam0) and 5000 (cam1) with times from 0 s: the rows are the record's
    nominal frame times, not 30-156 s of counters."""
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, seed=3))
    shifted = tracks.assign(frame=tracks["frame"] + np.where(tracks["camera"] == "cam0", 1000, 5000))
    rec, ref = (reconstruct_exact(session, t, cals) for t in (shifted, tracks))
    pd.testing.assert_frame_equal(rec.angles, ref.angles)


def test_pivot_marker_tracks_a_moving_suspension_point(tmp_path):
    session = make_session(tmp_path / "s", pivot=True)
    cals = two_cameras()
    cfg = SynthConfig(duration_s=10.0, platform_offset_s=1.0, seed=13)
    tracks, truth, _ = synth_tracks(session, cals, cfg)
    rec = reconstruct_exact(session, tracks, cals)  # no log: dA is in the state
    assert rec.layout.pivot
    settled = rec.t_s > 1.0  # the filter starts with A unknown to +-0.3 m
    dA = rec.A - suspension_truth(rec.t_s, cfg)
    assert np.sqrt(np.mean(np.sum(dA[settled] ** 2, axis=1))) < 2e-3
    rmse = check_honest(rec, truth)
    assert np.all(rmse <= 0.15), rmse


def test_one_camera_does_not_put_the_pivot_offset_in_the_state(tmp_path, caplog):
    """One camera sees the pivot only as a ray: with dA in the state its depth traded against the
    angles (sweep 6: 1-17 deg). A stays at the suspension point, with a word on how far its image moved."""
    session = make_session(tmp_path / "s", pivot=True, cameras=("cam0",))
    cals = {"cam0": look_at_camera("cam0", OBLIQUE)}
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, sigma_px=0.1, outlier_rate=0.0, seed=5))
    with caplog.at_level("INFO"):
        rec = reconstruct_exact(session, tracks, cals)
    assert not rec.layout.pivot
    assert "only camera 'cam0' sees the pivot marker 'tip'" in caplog.text and "moved by 0.1" in caplog.text
    assert np.all(np.sqrt(np.mean(angle_errors(rec.angles, truth) ** 2, axis=0)) <= 0.3)


def test_the_pivot_takes_up_the_calibration_error_it_explains(tmp_path):
    """With the pivot offset in the state, a world-pose error is partly absorbed by dA: the
    calibration share must propagate through it (sweep 6: without, std 4-25x the error)."""
    session = make_session(tmp_path / "s", pivot=True)
    cals = {name: with_stated_uncertainty(cal) for name, cal in two_cameras().items()}
    tracks, _, _ = synth_tracks(session, cals, SynthConfig(duration_s=4.0, sigma_px=0.05, outlier_rate=0.0,
                                                           drop_rate=0.0, seed=29))
    calib = [c for c in COLUMNS if c.endswith("_std_calib_deg")]
    with_pivot = reconstruct(session, tracks, cals).angles[calib].median().to_numpy()
    without = reconstruct(make_session(tmp_path / "n"), tracks, cals).angles[calib].median().to_numpy()
    assert np.all(with_pivot < 0.8 * without), (with_pivot, without)


def test_rejected_rows_and_unknown_cameras_are_ignored(tmp_path):
    session = make_session(tmp_path / "s", double=False)
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=5.0, outlier_rate=0.0, seed=17))
    junk = tracks.sample(frac=0.2, random_state=0).assign(u_px=5.0, v_px=5.0, status="rejected")
    other = tracks.head(50).assign(camera="cam9", u_px=1.0)
    rec = reconstruct_exact(session, pd.concat([tracks, junk, other], ignore_index=True), cals)
    assert rec.info["n_gated"] <= 3
    assert np.all(np.sqrt(np.mean(angle_errors(rec.angles, truth)[:, :2] ** 2, axis=0)) <= 0.1)


def test_calibration_std_covers_calibration_errors(tmp_path):
    """Calibrations drawn from their stated covariance: the angle offsets they cause match std_calib.

    One camera: two cameras whose calibrations disagree by more than the pixel noise gate each
    other's markers (docs/reconstruction.md, limits)."""
    session = make_session(tmp_path / "s", cameras=("cam0",))
    cals = {"cam0": with_stated_uncertainty(look_at_camera("cam0", OBLIQUE))}
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=4.0, sigma_px=0.05, outlier_rate=0.0,
                                                               drop_rate=0.0, seed=23))
    rng = np.random.default_rng(4)
    offsets, std_calib = [], []
    for _ in range(6):
        drawn = perturbed_calibrations(cals, rng, {name: None for name in cals})
        rec = reconstruct(session, tracks, drawn)
        offsets.append(np.mean(angle_errors(rec.angles, truth), axis=0))
        std_calib.append(rec.angles[[c for c in COLUMNS if c.endswith("_std_calib_deg")]].median().to_numpy())
    total = rec.angles[STD_COLS].to_numpy()
    filt = rec.angles[[c for c in COLUMNS if c.endswith("_std_filter_deg")]].to_numpy()
    shares = [rec.angles[[c for c in COLUMNS if c.endswith(f"_std_{part}_deg")]].to_numpy()
              for part in ("calib", "timing", "slow", "log")]
    np.testing.assert_allclose(total**2, filt**2 + sum(share**2 for share in shares), rtol=1e-9)
    ratio = np.sqrt(np.mean(np.square(std_calib), axis=0) / np.mean(np.square(offsets), axis=0))
    assert np.all((ratio > 0.4) & (ratio < 2.5)), ratio  # 6 draws x 4 angles: a loose band


def test_inter_frame_video_adds_its_slow_and_correlated_errors(tmp_path):
    """A codec predicting pictures from earlier ones errs slowly (an mp4v session's error exceeded the
    same setup's in PNG frames by 0.02-0.05 deg), and where the calibrations are estimated the cameras'
    disagreement leaves that to them: with picture types in tracks.csv the slow share is at least the
    one SLOW_ERROR_PRIOR_PX gives. Its errors are also correlated over a few pictures, which the
    smoother's white-noise std under-counts: the codec share makes the two CODEC_ERROR_OVER_FILTER_STD
    times the smoother's std, in quadrature, and it is zero for lossless frames."""
    session = make_session(tmp_path / "s")
    cals = {name: with_stated_uncertainty(cal) for name, cal in two_cameras().items()}
    tracks, _, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, outlier_rate=0.0, seed=4))
    slow, codec = SLOW_STD_COLUMNS, CODEC_STD_COLUMNS
    plain = reconstruct(session, tracks, cals).angles
    coded = reconstruct(session, tracks.assign(picture=np.where(tracks["frame"] % 12 == 0, "I", "P")), cals).angles
    assert (plain[slow].median() < 0.5 * coded[slow].median()).all() and (coded[slow].median() > 0.002).all()
    assert (plain[codec].to_numpy() == 0).all()
    filt = coded[FILTER_STD_COLUMNS].to_numpy()
    assert np.allclose(np.hypot(filt, coded[codec].to_numpy()), CODEC_ERROR_OVER_FILTER_STD * filt, equal_nan=True)
    shares = [coded[FILTER_STD_COLUMNS].to_numpy() ** 2] + [coded[part].to_numpy() ** 2 for part in PART_STD_COLUMNS]
    assert np.allclose(np.sqrt(sum(shares)), coded[STD_COLUMNS].to_numpy(), equal_nan=True)  # all in the total


def test_a_calibration_file_without_uncertainty_adds_none_and_says_so(tmp_path, caplog):
    """No invented numbers: a file stating no uncertainty (rms_px 0.2, no quality report) adds no
    calibration std and a warning names the camera; a stated pose std is used."""
    import logging
    session = make_session(tmp_path / "s", cameras=("cam0",))
    plain = dataclasses.replace(look_at_camera("cam0", OBLIQUE), rms_px=0.2)
    tracks, _, _ = synth_tracks(session, {"cam0": plain}, SynthConfig(duration_s=3.0, seed=29))
    calib_std = [c for c in COLUMNS if c.endswith("_std_calib_deg")]
    with caplog.at_level(logging.WARNING):
        rec = reconstruct(session, tracks, {"cam0": plain})
    assert (rec.angles[calib_std].to_numpy() == 0).all()
    assert "camera 'cam0': its calibration states no uncertainty of its intrinsics" in caplog.text
    stated = reconstruct(session, tracks, {"cam0": with_stated_uncertainty(plain)})
    assert (stated.angles[calib_std].median() > 0.01).all()
    # an unknown RMS (NaN: the file has no rms_px) warns once, however often the calibration is used
    unknown = dataclasses.replace(plain, rms_px=float("nan"), tvec=np.asarray(plain.tvec) + 1e-3)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        for _ in range(2):
            reconstruct(session, tracks, {"cam0": unknown})
    assert caplog.text.count("states no uncertainty") == 1


def test_a_longer_lens_model_gets_the_same_calibration_std(tmp_path):
    """A calibration file with OpenCV's rational model (8 dist numbers, an extension the reader
    keeps) is reconstructed with its stated uncertainty; with negligible extra terms its
    calibration std equals the 5-number model's (the stage raised on the Jacobian's shape)."""
    session = make_session(tmp_path / "s", cameras=("cam0",))
    five = with_stated_uncertainty(look_at_camera("cam0", OBLIQUE))
    eight = dataclasses.replace(five, dist=np.r_[np.asarray(five.dist, float), 1e-12, 0.0, 0.0])
    tracks, _, _ = synth_tracks(session, {"cam0": five}, SynthConfig(duration_s=2.0, seed=31))
    calib_std = [c for c in COLUMNS if c.endswith("_std_calib_deg")]
    std5 = reconstruct(session, tracks, {"cam0": five}).angles[calib_std].to_numpy()
    std8 = reconstruct(session, tracks, {"cam0": eight}).angles[calib_std].to_numpy()
    assert np.isfinite(std8).all() and (np.median(std8, axis=0) > 0.01).all()
    np.testing.assert_allclose(std8, std5, rtol=1e-6)


def test_a_record_shorter_than_the_tuning_burn_in_is_reconstructed(tmp_path):
    """20 frames (fewer than the 30 events the noise tuning skips at the start): angles, no crash."""
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=0.6, sigma_px=0.3, outlier_rate=0.0))
    rec = reconstruct_exact(session, tracks, cals)
    assert len(rec.angles) == len(truth) and np.isfinite(rec.angles[STD_COLS].to_numpy()).all()
    assert np.abs(angle_errors(rec.angles, truth)).max() < 1.0


def test_a_frame_whose_markers_were_seen_but_gated_is_measured(tmp_path):
    """The contract's "measured": some camera saw the markers at that frame. A frame whose every
    marker is an outlier the filter gates was still seen; a frame no camera has is bridged."""
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, _, _ = synth_tracks(session, cals, SynthConfig(duration_s=4.0, sigma_px=0.2, outlier_rate=0.0,
                                                           drop_rate=0.0))
    far = tracks["frame"] == 60
    tracks.loc[far, ["u_px", "v_px"]] += 40.0  # every marker of frame 60, both cameras: outliers
    tracks = tracks[tracks["frame"] != 80]  # frame 80: nobody saw anything
    rec = reconstruct_exact(session, tracks, cals)
    status = rec.angles.set_index(np.rint(rec.angles["t_s"] / 0.03).astype(int))["status"]
    assert rec.info["n_gated"] >= 4
    assert status[60] == "measured" and status[80] == "bridged" and status[59] == "measured"


def test_a_log_starting_after_the_video_starts_the_filter_at_its_first_covered_frame(tmp_path):
    """The first 0.4 s without A(t): empty rows; the filter must start at the first covered frame,
    not predict x0 forward from the record's start (psi2 was 818 deg there, std 0.9)."""
    offset = 3.25
    session = make_session(tmp_path / "s")
    cals = two_cameras()
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=6.0, platform_offset_s=offset, seed=12))
    frame = platform_log_frame(6.0, offset)
    frame[frame["t_s"] >= offset + 0.4].to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    rec = reconstruct_exact(session, tracks, cals, plog, {"offset_s": offset, "drift_ppm": 0.0, "method": "manual"})
    before = rec.angles["t_s"].to_numpy() < plog.t_s[0] - offset
    assert 13 <= before.sum() <= 15 and rec.angles.loc[before, "theta1_deg"].isna().all()
    err = angle_errors(rec.angles, truth)[~before[: len(truth)]]
    assert np.all(np.abs(err) <= 0.3) and np.all(np.sqrt(np.mean(err ** 2, axis=0)) <= 0.1)


def test_a_barely_seen_angle_is_named_in_a_warning(caplog):
    from pipeline.reconstruct import _warn_poorly_seen
    std = pd.DataFrame({"theta1_std_deg": [0.03] * 5, "psi1_std_deg": [0.6] * 5, "theta2_std_deg": [0.05] * 5,
                        "psi2_std_deg": [3.1] * 5})
    _warn_poorly_seen(std, 1)
    assert "the cameras barely see psi1 0.60, psi2 3.10" in caplog.text and "theta" not in caplog.text
    assert "line of sight" in caplog.text


def test_a_joint_covariance_that_is_not_one_is_said_and_gives_no_nan_std(caplog):
    from pipeline.reconstruct_std import calibration_std
    G = np.array([[[1.0, 1.0]]])  # one frame, one angle, two pixels
    C = np.array([[[1.0, -2.0], [-2.0, 1.0]]])  # not positive semi-definite: variance 1 + 1 - 4 < 0
    with caplog.at_level(logging.WARNING):
        std = calibration_std(G, C, 1)
    assert np.isfinite(std).all() and std[0, 0] == 0.0
    assert "not positive semi-definite" in caplog.text
    assert calibration_std(G, np.array([[[1.0, 0.5], [0.5, 1.0]]]), 1)[0, 0] == pytest.approx(np.sqrt(3.0))
