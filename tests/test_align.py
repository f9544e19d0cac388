"""Clock alignment from the tracked pivot/deck markers against a synthetic platform log."""

from __future__ import annotations

import logging

import numpy as np
import pytest

import align_fit_synth as synth
from pipeline.align import INTRA_LAG_STD_S, estimate_alignment
from pipeline.errors import DataError, StageError
from pipeline.platform_log import read_platform_log

OFFSET_S, DRIFT_PPM = 3.217, 40.0


def _setup(tmp_path, duration_s=30.0, log_span=(-5.0, 75.0), extra_toml="", **kw):
    """Session, 200 Hz log on the platform clock, tracks on the camera clock; returns (session, tracks, log)."""
    session = synth.write_session(tmp_path, extra_toml)
    log_kw = {k: kw[k] for k in ("amplitude", "pose") if k in kw}
    synth.platform_log_frame(*log_span, **log_kw).to_csv(tmp_path / "platform.csv", index=False)
    t_cam = np.arange(0.0, duration_s, synth.FRAME_S)
    tracks = synth.platform_tracks(t_cam, OFFSET_S, DRIFT_PPM, **kw)
    return session, tracks, read_platform_log(tmp_path / "platform.csv")


def test_auto_recovers_offset_and_drift(tmp_path):
    # 60 s: with 0.3 px noise the drift's 1-sigma is ~7 ppm here, ~16 ppm at 30 s (docs/alignment.md)
    session, tracks, plog = _setup(tmp_path, duration_s=60.0)
    result = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)
    out = result.to_json()
    assert out["method"] == "auto"
    assert abs(out["offset_s"] - OFFSET_S) < 2e-3
    assert abs(out["drift_ppm"] - DRIFT_PPM) < 20.0
    assert abs(out["offset_s"] - OFFSET_S) < 3 * out["offset_std_s"] + 1e-4
    assert abs(out["drift_ppm"] - DRIFT_PPM) < 3 * out["drift_std_ppm"]
    assert 0.0 < out["quality"] <= 1.0 and out["covers"] is True
    assert out["residual_px"] == pytest.approx(0.3 * np.sqrt(2), rel=0.3)  # per-sample norm of 2-D 0.3 px noise


def test_predicted_pictures_lag_is_taken_out_of_the_offset(tmp_path):
    """An mp4-like pivot track: its P pictures (11 in 12) show the pivot 4 ms late. Taken as it
    is, the offset would carry most of that lag; measured against the intra pictures, it does not."""
    session, tracks, plog = _setup(tmp_path)
    tracks["picture"] = np.where(tracks["frame"] % 12 == 0, "I", "P")
    lagged = tracks.copy()
    for _, rows in tracks.groupby("marker"):  # each marker's rows in time order
        rate = np.gradient(rows[["u_px", "v_px"]].to_numpy(), rows["t_s"], axis=0)
        lagged.loc[rows.index, ["u_px", "v_px"]] -= 0.004 * rate * (rows["picture"] == "P").to_numpy()[:, None]
    cams = {"cam0": synth.camera()}
    plain = estimate_alignment(session, lagged.drop(columns="picture"), cams, plog)
    fixed = estimate_alignment(session, lagged, cams, plog)
    assert plain.offset_s - OFFSET_S < -2.5e-3  # the lag, in the offset
    assert abs(fixed.offset_s - OFFSET_S) < 1e-3
    assert abs(fixed.drift_ppm - DRIFT_PPM) < 3 * fixed.drift_std_ppm
    # the intra pictures' own lag is unseen: the offset's std keeps a floor for it, frame folders none
    assert fixed.extra["offset_std_codec_s"] == INTRA_LAG_STD_S and fixed.offset_std_s >= INTRA_LAG_STD_S
    assert fixed.extra["offset_std_mid_s"] >= INTRA_LAG_STD_S
    assert "offset_std_codec_s" not in plain.extra and plain.offset_std_s < INTRA_LAG_STD_S


def test_offset_found_far_from_the_search_centre(tmp_path):
    session, tracks, plog = _setup(tmp_path, extra_toml="[alignment]\noffset_s = 15.0\nsearch_s = 14.0\n")
    result = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)
    assert abs(result.offset_s - OFFSET_S) < 2e-3


def test_manual_takes_the_session_numbers(tmp_path):
    manual = "[alignment]\nmethod = \"manual\"\noffset_s = 1.5\ndrift_ppm = -7.0\n"
    session, tracks, plog = _setup(tmp_path, extra_toml=manual)
    out = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog).to_json()
    assert (out["method"], out["offset_s"], out["drift_ppm"]) == ("manual", 1.5, -7.0)
    assert out["offset_std_s"] == 0.0 and out["drift_std_ppm"] == 0.0 and out["quality"] is None


def test_no_log_gives_method_none(tmp_path):
    session, tracks, _ = _setup(tmp_path)
    out = estimate_alignment(session, tracks, {"cam0": synth.camera()}, None).to_json()
    assert out["method"] == "none"
    assert all(out[k] is None for k in ("offset_s", "offset_std_s", "drift_ppm", "drift_std_ppm", "quality"))


def test_still_platform_is_a_stage_error(tmp_path):
    session, tracks, plog = _setup(tmp_path, amplitude=0.002)
    with pytest.raises(StageError, match="too weak to align"):
        estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_periodic_excitation_is_ambiguous(tmp_path):
    def sine(t):  # one pure 4 s roll: every 4 s of offset fits as well
        return 4.0 * np.sin(2 * np.pi * np.asarray(t) / 4.0), 0.0 * np.asarray(t)

    session, tracks, plog = _setup(tmp_path, pose=sine)
    with pytest.raises(StageError, match="no clear clock offset"):
        estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_log_not_covering_the_video_names_the_file(tmp_path):
    session, tracks, plog = _setup(tmp_path, log_span=(-30.0, 5.0))
    # the best offset within 0 +- 20 s (-20 s) covers 25 of the 30 s; the search centre only 5 s
    with pytest.raises(DataError, match=r"platform\.csv.*does not cover camera time.*offset -20\.0.*covered 83 %"):
        estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_log_shorter_than_the_video_says_so_first(tmp_path):
    """A 10 s log for a 30 s video covers it at no offset: the error says that before where it fits best
    (an outside check read the best-fitting offset alone as a wrong estimate)."""
    session, tracks, plog = _setup(tmp_path, log_span=(OFFSET_S, OFFSET_S + 10.0))
    with pytest.raises(DataError, match=r"platform\.csv: the platform log spans (9\.99|10\.00) s, the video (29\.9\d|30\.00) s, so no "
                                         r"clock offset lets it cover 90 % of the video; at the offset that covers "
                                         r"most: .*does not cover camera time"):
        estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_clocks_counting_unix_time_give_the_clock_difference_at_the_record(tmp_path, caplog):
    """Camera and log on Unix time (t ~ 1.8e9 s, an outside check): offset_s refers to camera time 0, where
    the drift's std makes it hours uncertain; the extension clock_difference_mid_s is the usable number."""
    epoch = 1.8e9
    session = synth.write_session(tmp_path)
    synth.platform_log_frame(epoch - 5.0, epoch + 40.0).to_csv(tmp_path / "platform.csv", index=False)
    tracks = synth.platform_tracks(epoch + np.arange(0.0, 30.0, synth.FRAME_S), OFFSET_S, 0.0)
    with caplog.at_level(logging.INFO):
        out = estimate_alignment(session, tracks, {"cam0": synth.camera()},
                                 read_platform_log(tmp_path / "platform.csv")).to_json()
    assert out["offset_std_s"] > 100.0 and abs(out["clock_difference_mid_s"] - OFFSET_S) < 2e-3
    assert abs(out["clock_difference_mid_s"] - OFFSET_S) < 3 * out["offset_std_mid_s"] + 1e-4
    assert "offset_s refers to camera time 0" in caplog.text


def test_log_covering_most_of_the_video_warns_and_aligns(tmp_path, caplog):
    session, tracks, plog = _setup(tmp_path, log_span=(-5.0, OFFSET_S + 28.5))
    with caplog.at_level(logging.WARNING):
        out = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog).to_json()
    assert "does not cover camera time" in caplog.text
    assert out["covers"] is False and out["covered_s"][1] == pytest.approx(28.5 - OFFSET_S + OFFSET_S, abs=0.05)
    assert abs(out["offset_s"] - OFFSET_S) < 2e-3


def test_no_platform_marker_tracked_is_a_stage_error(tmp_path):
    session, tracks, plog = _setup(tmp_path)
    with pytest.raises(StageError, match="manual"):
        estimate_alignment(session, tracks[tracks["marker"] == "hook"], {"cam0": synth.camera()}, plog)


def test_log_outside_the_whole_search_fails_cleanly(tmp_path):
    """No sample of the log inside centre +- search: the coverage error, and no numpy warning on the way."""
    import warnings
    session, tracks, plog = _setup(tmp_path, log_span=(500.0, 530.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(DataError, match=r"platform\.csv.*does not cover camera time"):
            estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_a_gap_in_the_log_is_reported_filled_and_left_out(tmp_path, caplog):
    """0.8 s of the log missing: linear interpolation bends the swell there; the fill and the
    masked samples keep the offset where it is."""
    session, tracks, _ = _setup(tmp_path)
    frame = synth.platform_log_frame(-5.0, 75.0)
    gap = (OFFSET_S + 10.0, OFFSET_S + 10.8)
    frame[(frame.t_s < gap[0]) | (frame.t_s > gap[1])].to_csv(tmp_path / "gappy.csv", index=False)
    with caplog.at_level(logging.WARNING):
        plog = read_platform_log(tmp_path / "gappy.csv")
    assert "gappy.csv: 1 gap(s) in the log" in caplog.text and len(plog.gaps) == 1
    assert not plog.measured([gap[0] + 0.4])[0] and plog.measured([gap[0] - 0.1, gap[1] + 0.1]).all()
    out = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog).to_json()
    assert abs(out["offset_s"] - OFFSET_S) < 2e-3 and out["covers"] is True


def test_a_log_starting_late_is_a_coverage_error_at_the_true_offset(tmp_path):
    """The log starts 6 s into a 30 s video: at the true offset it covers 80 %. Lags covering 90 %
    would all be wrong ones; the search must find the true one and say how little it covers."""
    session, tracks, plog = _setup(tmp_path, log_span=(OFFSET_S + 6.0, 75.0))
    with pytest.raises(DataError, match=r"does not cover camera time \[0\.000, 6\.0\d\d\] s \(offset 3\.2[12]\d s.*"
                                         r"covered 80 %"):
        estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)


def test_slow_tracking_errors_widen_the_clock_std(tmp_path):
    """A tracked centre errs slowly too (the tracker's shading, a codec's groups of pictures): errors
    correlated over a second are not averaged by clusters of 0.2 s, and the drift's std claimed
    2.5-2.8x too little over 16 draws of 20 s with 0.1 px of such error (z rms; 1.7 with the scores'
    correlation over HAC_S counted)."""
    session, _, plog = _setup(tmp_path, duration_s=20.0)
    t_cam = np.arange(0.0, 20.0, synth.FRAME_S)
    keep = np.exp(-synth.FRAME_S / 0.5)  # AR(1) with a 0.5 s time constant, 0.1 px stationary std
    z = []
    for seed in range(16):
        tracks = synth.platform_tracks(t_cam, OFFSET_S, DRIFT_PPM, noise_px=0.05, seed=seed)
        rng = np.random.default_rng(100 + seed)
        for rows in tracks.groupby("marker").groups.values():
            kicks = rng.normal(0.0, 0.1 * np.sqrt(1 - keep**2), (len(rows), 2))
            kicks[0] = rng.normal(0.0, 0.1, 2)
            slow = np.zeros_like(kicks)
            for k in range(len(rows)):
                slow[k] = keep * slow[k - 1] + kicks[k] if k else kicks[0]
            tracks.loc[rows, ["u_px", "v_px"]] += slow
        result = estimate_alignment(session, tracks, {"cam0": synth.camera()}, plog)
        z.append((result.drift_ppm - DRIFT_PPM) / result.drift_std_ppm)
    assert np.sqrt(np.mean(np.square(z))) < 2.1
