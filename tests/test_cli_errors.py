"""The broken-input battery: every bad input of issue 7 gives its one-line message and exit code.

A tiny session (tests/fake_results.py: 2 cameras, 25 frames of 320x240, calibration files,
a platform log, manual alignment) is processed once up to the align stage; each test copies
it with those results, breaks one thing and runs the CLI (``pipeline.__main__.main``, one
case as a real subprocess). Every case checks the exit code (pipeline/errors.py), the
message naming the file, key or frame, no traceback, the inputs byte-for-byte unchanged
and the previous results intact (or, for a recoverable fault, the run going on).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from conftest import REPO, replace_line
from fake_results import write_session as write_fake_session

from pipeline.__main__ import main

pytest.importorskip("pipeline.track", reason="needs pipeline.track")
pytest.importorskip("pipeline.align", reason="needs pipeline.align")

MANUAL = '\n[alignment]\nmethod = "manual"\n'


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """Work folders (session, results after `align`) and a pristine copy of both.

    The stage hashes hold absolute input paths, so each test restores the pristine copy to
    the same work paths: the previous results are then up to date, as after a real run.
    """
    root = tmp_path_factory.mktemp("battery")
    work, pristine = root / "work", root / "pristine"
    session = write_fake_session(work / "session")
    (session / "session.toml").write_text((session / "session.toml").read_text() + MANUAL)
    with _restored_logging():
        assert main(["align", str(session), "--out", str(work / "results")]) == 0
    shutil.copytree(work, pristine)  # copy2 keeps mtimes, which the frame fingerprints use
    return work, pristine


@pytest.fixture
def case(prepared):
    """(session, results) restored from the pristine copy; the test breaks one thing."""
    work, pristine = prepared
    shutil.rmtree(work)
    shutil.copytree(pristine, work)
    return work / "session", work / "results"


class _restored_logging:
    """main() installs its own stderr handler on the root logger; put pytest's back after."""

    def __enter__(self):
        root = logging.getLogger()
        self.saved = (root.handlers[:], root.level)

    def __exit__(self, *exc):
        root = logging.getLogger()
        root.handlers[:], root.level = self.saved[0], self.saved[1]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli(capsys, command: str, session: Path, results: Path, *extra: str) -> tuple[int, str]:
    """Run the CLI; returns (exit code, stderr)."""
    with _restored_logging():
        code = main([command, str(session), "--out", str(results), *extra])
    return code, capsys.readouterr().err


def assert_fails(capsys, session: Path, results: Path, command: str, code: int, *needles: str) -> str:
    """The command fails with ``code`` and one ERROR line holding every needle; nothing lost."""
    inputs, previous = _digest(session), _digest(results)
    got, err = _cli(capsys, command, session, results)
    errors = [line for line in err.splitlines() if line.startswith("ERROR")]
    assert got == code, err
    assert len(errors) == 1 and all(n in errors[0] for n in needles), err
    assert "Traceback" not in err
    assert _digest(session) == inputs, "inputs modified"
    # earlier stages whose inputs changed may re-run (new outputs, new manifests); no result may change or vanish
    after = _digest(results)
    changed = [k for k, v in previous.items()
               if not k.endswith(".log") and not k.startswith(".stages/") and after.get(k) != v]
    assert not changed, f"previous results changed: {changed}"
    return err


def _edit_toml(session: Path, pattern: str, new: str) -> None:
    toml = session / "session.toml"
    toml.write_text(replace_line(toml.read_text(), pattern, new))


# --------------------------------------------------------------------------- session.toml
def test_missing_key(case, capsys):
    _edit_toml(case[0], "main_cable_m", "")
    assert_fails(capsys, *case, "track", 3, "session.toml", "'rig.main_cable_m'", "missing required key")


def test_misspelt_key_suggests_the_right_one(case, capsys):
    _edit_toml(case[0], "main_cable_m", "main_cabel_m = 1.0")
    err = assert_fails(capsys, *case, "track", 3, "'rig.main_cable_m'", "found 'main_cabel_m': misspelt?")
    assert "unknown key 'rig.main_cabel_m' ignored; did you mean 'main_cable_m'?" in err


def test_negative_length(case, capsys):
    _edit_toml(case[0], "link_cable_m", "link_cable_m = -0.5")
    assert_fails(capsys, *case, "track", 3, "session.toml", "'rig.link_cable_m'", "must be positive")


def test_nan_value(case, capsys):
    _edit_toml(case[0], "hook_mass_kg", "hook_mass_kg = nan")
    assert_fails(capsys, *case, "track", 3, "'rig.hook_mass_kg'", "must be finite")


def test_value_with_units_in_a_string(case, capsys):
    _edit_toml(case[0], "main_cable_m", 'main_cable_m = "100 cm"')
    assert_fails(capsys, *case, "track", 3, "'rig.main_cable_m'", "must be a number")


def test_camera_with_no_calibration(case, capsys):
    _edit_toml(case[0], 'calibration = "calib/cam0.json"', "")
    (case[0] / "calib" / "cam0.json").unlink()
    assert_fails(capsys, *case, "track", 3, "camera[0].calibration", "needs a calibration file or intrinsics_images")


def test_calibration_file_named_but_absent(case, capsys):
    (case[0] / "calib" / "cam1.json").unlink()
    assert_fails(capsys, *case, "track", 4, "cam1.json")


def test_calibration_for_another_image_size(case, capsys):
    """Frames of another size than the calibration's: one error naming the file and the key,
    not one warning per frame and a later stage failing for want of tracks."""
    path = case[0] / "calib" / "cam1.json"
    data = json.loads(path.read_text())
    data["image_size"] = [2 * data["image_size"][0], 2 * data["image_size"][1]]
    path.write_text(json.dumps(data))
    err = assert_fails(capsys, *case, "calibrate", 4, "camera 'cam1'", "cam1.json (key image_size)", "is for")
    assert "differs from" not in err


def test_calibration_file_without_image_size_takes_the_frames(case, capsys):
    """image_size is left out of a calibration file: the frames' size is used (not a guess from the
    principal point, which then failed as a size mismatch naming a key the file does not have)."""
    path = case[0] / "calib" / "cam1.json"
    data = json.loads(path.read_text())
    size = data.pop("image_size")
    data["K"][0][2] += 3.0  # a principal point off the image centre
    path.write_text(json.dumps(data))
    code, err = _cli(capsys, "calibrate", *case)
    assert code == 0, err
    written = json.loads((case[1] / "calibration" / "board" / "cam1.json").read_text())
    assert written["image_size"] == size and "image_size_guessed" not in written


def test_board_images_without_a_board(case, capsys):
    boards = case[0] / "calib" / "boards"
    boards.mkdir()
    for i in range(3):
        cv2.imwrite(str(boards / f"img_{i}.png"), np.full((240, 320), 128 + 20 * i, np.uint8))
    _edit_toml(case[0], 'calibration = "calib/cam0.json"', 'intrinsics_images = "calib/boards/"')
    (case[0] / "calib" / "cam0.json").unlink()
    err = assert_fails(capsys, *case, "track", 4, "camera 'cam0'", "usable board images", "calib/boards")
    assert "img_0.png: rejected for intrinsics: board not found" in err


# --------------------------------------------------------------------------------- frames
def _frame_status(results: Path, camera: str, frame: int) -> set[str]:
    tracks = pd.read_csv(results / "tracks.csv")
    return set(tracks[(tracks["camera"] == camera) & (tracks["frame"] == frame)]["status"])


@pytest.mark.parametrize("damage", ["truncated", "garbage", "wrong_size"])
def test_bad_frame_is_marked_missing_and_the_run_goes_on(case, capsys, damage):
    session, results = case
    frame = session / "cam0" / "frame_000007.png"
    if damage == "truncated":
        frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    elif damage == "garbage":
        frame.write_bytes(b"\x89PNG not really" * 20)
    else:
        cv2.imwrite(str(frame), np.zeros((120, 160, 3), np.uint8))
    inputs = _digest(session)
    code, err = _cli(capsys, "track", session, results)
    assert code == 0 and "Traceback" not in err
    assert "camera 'cam0': frame 7: " in err, err
    assert _frame_status(results, "cam0", 7) == {"missing"}
    assert _frame_status(results, "cam0", 8) == {"ok"} and _frame_status(results, "cam1", 7) == {"ok"}
    assert _digest(session) == inputs


# --------------------------------------------------------------------------- platform log
def test_truncated_platform_log_drops_the_cut_row(case, capsys):
    log = case[0] / "platform.csv"
    text = log.read_text()
    log.write_text(text[: int(len(text) * 0.8)].rsplit(",", 1)[0])  # cut in the middle of a row
    code, err = _cli(capsys, "align", *case)
    assert code == 0 and "Traceback" not in err
    assert "platform.csv" in err and "garbled or non-finite rows dropped" in err


def test_garbled_rows_in_platform_log_are_dropped(case, capsys):
    log = case[0] / "platform.csv"
    lines = log.read_text().splitlines()
    lines[50] = "0.49,##,pitch?"
    log.write_text("\n".join(lines) + "\n")
    code, err = _cli(capsys, "align", *case)
    assert code == 0 and "Traceback" not in err
    assert "platform.csv: 1 garbled or non-finite rows dropped (first at data row 50)" in err


def test_a_failed_stage_is_an_exit_code_not_a_silent_zero(case, capsys, monkeypatch):
    """A non-essential stage that fails (here the recording, by a bug) leaves the others' outputs and the
    run's code is 7, so a script does not take the missing recording for done (an outside check's runs
    exited 0 with two stages failed)."""
    def broken(*_):
        raise RuntimeError("boom")
    monkeypatch.setattr("pipeline.rerun_log.write_recording", broken)
    code, err = _cli(capsys, "run", *case, "--from", "recording")
    failed = next(line for line in err.splitlines() if line.startswith("ERROR"))
    assert code == 7 and "recording failed (the summary says why)" in failed  # (this short case has no budget either)
    assert "internal error: RuntimeError: boom" in err
    assert "Traceback" not in err and (case[1] / "report.html").exists()


def test_unusable_platform_log(case, capsys):
    (case[0] / "platform.csv").write_bytes(os.urandom(300).replace(b"\n", b" "))
    assert_fails(capsys, *case, "align", 4, "platform.csv")


def test_platform_log_that_does_not_cover_the_video(case, capsys):
    log = case[0] / "platform.csv"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:31]) + "\n")  # 0 to 0.29 s; the frames span 0 to 0.96 s
    assert_fails(capsys, *case, "align", 4, "platform.csv", "does not cover camera time")


# ------------------------------------------------------------------- interrupted and resumed
def test_interrupted_run_keeps_results_and_resumes(case, capsys, monkeypatch):
    session, results = case
    import pipeline.track

    frame = session / "cam1" / "frame_000003.png"
    os.utime(frame, ns=(frame.stat().st_atime_ns, frame.stat().st_mtime_ns + 10**9))  # a re-captured frame
    real_track = pipeline.track.track_session

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline.track, "track_session", interrupted)
    err = assert_fails(capsys, session, results, "align", 130, "interrupted")
    monkeypatch.setattr(pipeline.track, "track_session", real_track)
    code, err = _cli(capsys, "align", session, results)
    assert code == 0, err
    assert "stage calibrate    up to date" in err and "stage track        done" in err and "stage align        done" in err


def test_subprocess_exit_code_and_single_line(case):
    """The real process: exit status and stderr as a user sees them."""
    _edit_toml(case[0], "hook_mass_kg", "hook_mass_kg = -20.0")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(case[0]), "--out", str(case[1])],
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 3
    assert proc.stderr.strip().splitlines() == [
        f"ERROR: {case[0] / 'session.toml'}: key 'rig.hook_mass_kg': must be positive, got -20"]


def test_verbose_flag_before_or_after_the_command():
    """The error messages say "run with -v": it works after the command as well as before it."""
    from pipeline.__main__ import _parser
    assert [_parser().parse_args(a).verbose for a in (["run", "s"], ["run", "s", "-v"], ["-v", "run", "s"])] == \
        [False, True, True]


def test_results_folder_that_cannot_be_written(case, capsys):
    """A results folder that cannot be made (here: under a file; a read-only session for another
    user) is one error naming it, not an internal error."""
    blocker = case[1].parent / "a_file"
    blocker.write_text("not a folder")
    code, err = _cli(capsys, "run", case[0], blocker / "results")
    errors = [line for line in err.splitlines() if line.startswith("ERROR")]
    assert code == 2 and len(errors) == 1, err
    assert "a_file/results: cannot write the results there" in errors[0] and "internal error" not in err
