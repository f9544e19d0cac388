"""The platform log reader: contract columns, garbled rows, irregular real logs, coverage."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import DataError
from pipeline.platform_log import check_coverage, read_platform_log

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "floating_platform_motion"


def _write(path, text):
    path.write_text(text)
    return path


def test_garbled_rows_are_dropped_with_a_warning(tmp_path, caplog):
    p = _write(tmp_path / "platform.csv", "t_s,roll_deg,pitch_deg,extra\n0,1,2,x\n0.1,bad,2,x\n0.2,1.5,2,x\n"
               "0.3,nan,2,x\n0.4,2,2,x\n0.5,2.5,2.5,x\n")
    with caplog.at_level(logging.WARNING):
        log = read_platform_log(p)
    assert "2 garbled or non-finite rows dropped" in caplog.text and "platform.csv" in caplog.text
    np.testing.assert_allclose(log.t_s, [0, 0.2, 0.4, 0.5])
    np.testing.assert_allclose(np.degrees(log.roll), [1, 1.5, 2, 2.5])
    assert np.all(log.yaw == 0) and np.all(log.heave == 0)


def test_an_empty_optional_column_counts_as_absent(tmp_path, caplog):
    """yaw and sway columns present but never filled: read as 0, no row dropped; a half-filled
    optional column still drops the rows it leaves empty."""
    p = _write(tmp_path / "platform.csv", "t_s,roll_deg,pitch_deg,yaw_deg,sway_m,heave_m\n"
               + "".join(f"{0.1 * k:.1f},{k},{-k},,,{0.01 * k}\n" for k in range(6)))
    with caplog.at_level(logging.WARNING):
        log = read_platform_log(p)
    assert len(log.t_s) == 6 and "dropped" not in caplog.text
    assert np.all(log.yaw == 0) and np.all(log.sway == 0)
    np.testing.assert_allclose(log.heave, 0.01 * np.arange(6))
    p.write_text(p.read_text().replace("0.2,2,-2,,,0.02", "0.2,2,-2,,,"))
    assert len(read_platform_log(p).t_s) == 5


def test_missing_column_names_file_and_column(tmp_path):
    p = _write(tmp_path / "platform.csv", "t_s,roll_deg\n0,1\n1,2\n")
    with pytest.raises(DataError, match=r"platform\.csv: missing column 'pitch_deg'"):
        read_platform_log(p)


def test_pose_at_interpolates_and_smoothed_keeps_slow_motion(tmp_path):
    t = np.arange(0, 10, 0.005)
    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"t_s": t, "roll_deg": 3 * np.sin(t) + rng.normal(0, 0.05, t.size), "pitch_deg": 0 * t,
                          "heave_m": 0.1 * t})
    frame.to_csv(tmp_path / "platform.csv", index=False)
    log = read_platform_log(tmp_path / "platform.csv")
    roll, _, _, tr = log.pose_at([2.0025])
    assert tr[0, 2] == pytest.approx(0.20025)
    smooth = log.smoothed(0.015)
    err = np.degrees(smooth.pose_at(t[100:-100])[0]) - 3 * np.sin(t[100:-100])
    assert np.std(err) < 0.5 * 0.05  # noise reduced, motion kept


def test_check_coverage(tmp_path, caplog):
    p = _write(tmp_path / "platform.csv", "t_s,roll_deg,pitch_deg\n" + "".join(f"{t},0,0\n" for t in range(10, 111)))
    log = read_platform_log(p)
    assert check_coverage(log, 0.0, 50.0, 20.0, 0.0) == (0.0, 50.0)
    with caplog.at_level(logging.WARNING):
        assert check_coverage(log, 0.0, 100.0, 15.0, 0.0) == (0.0, pytest.approx(95.0))
    assert "[95.000, 100.000] s" in caplog.text
    with pytest.raises(DataError, match=r"platform\.csv.*does not cover camera time \[0\.000, 30\.000\] s"):
        check_coverage(log, 0.0, 100.0, -20.0, 0.0)


@pytest.mark.realdata
@pytest.mark.skipif(not REAL.exists(), reason="../shared/realdata absent")
def test_real_floating_platform_log_reads(tmp_path):
    raw = pd.read_csv(next(REAL.glob("*.csv")))
    frame = raw.rename(columns={"roll": "roll_deg", "pitch": "pitch_deg", "yaw": "yaw_deg"})
    frame.insert(0, "t_s", (raw["timeStamp"] - raw["timeStamp"].iloc[0]) / 1000.0)  # epoch ms -> s
    frame.to_csv(tmp_path / "platform.csv", index=False)  # extra columns kept: the reader ignores them
    log = read_platform_log(tmp_path / "platform.csv")
    dt = np.diff(log.t_s)
    assert log.t_s.size > 0.99 * len(raw) and 10.0 < 1.0 / np.median(dt) < 11.5
    assert dt.std() > 1e-3  # irregular samples kept as they are
    assert np.abs(np.diff(np.degrees(log.yaw))).max() < 20.0  # unwrapped: no 360 deg jumps
    assert raw["yaw"].diff().abs().max() > 300.0  # the file does wrap at +-180 deg
    assert np.degrees(log.roll).mean() == pytest.approx(raw["roll"].mean(), abs=1e-6)


def test_a_gap_is_filled_along_the_motion_and_jitter_is_no_gap(tmp_path, caplog):
    """A swell of 6 s period, 0.6 s missing: the fill follows its curvature (linear interpolation
    is off by up to 0.2 deg there, the fill by 0.03); irregular sample times alone are not gaps."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 20, 0.005) + rng.uniform(-0.002, 0.002, 4000)
    swell = lambda x: 4.0 * np.sin(2 * np.pi * x / 6.0 + 0.3)  # noqa: E731
    frame = pd.DataFrame({"t_s": t, "roll_deg": swell(t) + rng.normal(0, 0.01, t.size), "pitch_deg": 0 * t})
    frame.to_csv(tmp_path / "jitter.csv", index=False)
    assert read_platform_log(tmp_path / "jitter.csv").gaps == ()
    missing = (t > 7.2) & (t < 7.8)
    frame[~missing].to_csv(tmp_path / "gap.csv", index=False)
    with caplog.at_level(logging.WARNING):
        log = read_platform_log(tmp_path / "gap.csv")
    assert "gap.csv: 1 gap(s) in the log" in caplog.text and "from t_s 7.19" in caplog.text
    (start, end, _), = log.gaps
    inside = (log.t_s > start) & (log.t_s < end)
    assert inside.sum() >= 100 and np.all(np.diff(log.t_s) > 0)
    fill_err = np.abs(np.degrees(log.roll[inside]) - swell(log.t_s[inside])).max()
    chord_err = np.abs(np.interp(log.t_s[inside], [start, end], swell(np.array([start, end])))
                       - swell(log.t_s[inside])).max()
    assert fill_err < 0.04 and chord_err > 4 * fill_err
    assert np.degrees(log.gaps[0].fill_error[0]) < 0.03  # the same fill tried beside the gap
    assert log.cropped(0.0, 5.0).gaps == ()
    (wide_start, wide_end, _), = log.smoothed(0.01).gaps  # the smoothing spreads the fill 3 sigma either side
    assert (wide_start, wide_end) == pytest.approx((start - 0.03, end + 0.03))


def test_a_gap_of_whole_steps_is_filled_without_a_twin_of_its_end(tmp_path):
    """1.01 s missing from a 100 Hz log (an outside check): the fill's last sample fell on the gap's
    end, 2e-14 s from it, and the report's smoothing spline (GCV) raised 'ill-posed' on the pair."""
    from pipeline.model import log_motion
    t = np.round(np.arange(0.0, 12.0, 0.01) + 0.23395, 6)
    frame = pd.DataFrame({"t_s": t, "roll_deg": 3.0 * np.sin(2 * np.pi * t / 8.0), "pitch_deg": np.sin(t)})
    frame[(t < 4.994) | (t > 6.003)].to_csv(tmp_path / "gap.csv", index=False)
    log = read_platform_log(tmp_path / "gap.csv")
    assert len(log.gaps) == 1 and np.diff(log.t_s).min() > 0.004
    log_motion(log.as_camera_sees_it(0.03), 0.0, 0.0)  # the report's and the recording's motion: no error


@pytest.mark.parametrize("gap_s, trusted", [(0.1, True), (0.4, False)])
def test_a_fill_in_fast_motion_is_tried_beside_the_gap(tmp_path, gap_s, trusted):
    """Motion at a pendulum's periods (0.9 s and 1.3 s): a short gap is filled through a shorter reach and
    its trial error says so; a 0.4 s gap is beyond a cubic, and its trial error says that too."""
    rng = np.random.default_rng(2)
    t = np.arange(0, 12, 0.005)
    motion = lambda x: 1.5 * np.sin(2 * np.pi * x / 0.9) + 1.2 * np.sin(2 * np.pi * x / 1.3)  # noqa: E731
    frame = pd.DataFrame({"t_s": t, "roll_deg": motion(t) + rng.normal(0, 0.01, t.size), "pitch_deg": 0 * t})
    frame[(t < 6.0) | (t > 6.0 + gap_s)].to_csv(tmp_path / "gap.csv", index=False)
    log = read_platform_log(tmp_path / "gap.csv")
    gap = log.gaps[0]
    inside = (log.t_s > gap.start) & (log.t_s < gap.end)
    fill_err = np.sqrt(np.mean((np.degrees(log.roll[inside]) - motion(log.t_s[inside])) ** 2))
    trial = np.degrees(gap.fill_error[0])
    if trusted:
        assert fill_err < 0.03 and trial < 0.03  # through the swell's 0.5 s reach: 0.33 deg
    else:
        assert fill_err > 0.1 and trial > 0.1


def test_a_clock_coarser_than_the_rate_is_put_back_on_the_sample_grid(tmp_path, caplog):
    """200 Hz, stamps written to 10 ms: pairs of equal stamps, the others up to 5 ms off (sweep 5)."""
    t = 1.22 + np.arange(1000) / 200.0
    roll = 5.0 * np.sin(2 * np.pi * t / 6.0) + np.random.default_rng(0).normal(0.0, 0.01, t.size)  # a real log's noise
    frame = pd.DataFrame({"t_s": t.round(2), "roll_deg": roll, "pitch_deg": 0.0})
    path = tmp_path / "platform.csv"
    frame.to_csv(path, index=False)
    with caplog.at_level(logging.WARNING):
        plog = read_platform_log(path)
    assert "coarser than its rate" in caplog.text
    assert len(plog.t_s) == 1000 and np.max(np.abs(plog.t_s - t)) < 5e-4  # was up to 5 ms, half the rows lost
    # irregular stamps (an extra row every 25th) are no grid: the first row of each stamp is kept
    extra = pd.concat([frame, frame.iloc[::25].assign(roll_deg=frame.roll_deg.iloc[1::25].to_numpy()[:40])])
    extra.to_csv(path, index=False)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        plog = read_platform_log(path)
    assert "not a regular grid" in caplog.text and np.all(np.diff(plog.t_s) > 0)
