"""The stage graph re-runs a stage exactly when its inputs changed, and resumes after a crash."""

from __future__ import annotations

import pytest

from pipeline import stages
from pipeline.session import load_session


def _toy_graph(calls: list[str], fail_second: dict):
    """Two stages: 'first' reads the platform log and writes a.txt; 'second' reads a.txt."""

    def first(ctx):
        calls.append("first")
        (ctx.out / "a.txt").write_text(ctx.session.platform.log.read_text())

    def second(ctx):
        calls.append("second")
        if fail_second.get("fail"):
            raise KeyboardInterrupt
        (ctx.out / "b.txt").write_text((ctx.out / "a.txt").read_text().upper())

    return (
        stages.Stage("first", first, lambda s: ["a.txt"], lambda s: [s.platform.log], (), ("platform",),
                     ("pipeline.stages",)),
        stages.Stage("second", second, lambda s: ["b.txt"], lambda s: [], ("first",), ("fit",), ("pipeline.stages",)),
    )


@pytest.fixture
def toy(write_session, monkeypatch):
    folder = write_session()
    (folder / "platform.csv").write_text("t_s,roll_deg,pitch_deg\n0,0,0\n")
    calls, fail = [], {}
    monkeypatch.setattr(stages, "STAGES", _toy_graph(calls, fail))
    return folder, calls, fail


def test_skips_when_nothing_changed_and_reruns_downstream_on_change(toy):
    folder, calls, _ = toy
    out = folder / "results"
    stages.run_stages(load_session(folder), out)
    assert calls == ["first", "second"]
    stages.run_stages(load_session(folder), out)
    assert calls == ["first", "second"], "nothing changed: nothing re-runs"
    (folder / "platform.csv").write_text("t_s,roll_deg,pitch_deg\n0,1,0\n")
    stages.run_stages(load_session(folder), out)
    assert calls[2:] == ["first", "second"], "an input file changed: the stage and its dependants re-run"
    assert (out / "b.txt").read_text().startswith("T_S")


def test_config_change_reruns_only_the_stage_that_reads_it(toy):
    folder, calls, _ = toy
    stages.run_stages(load_session(folder), folder / "results")
    toml = folder / "session.toml"
    toml.write_text(toml.read_text().replace('window_s = [0.0, 60.0]', 'window_s = [0.0, 30.0]'))
    stages.run_stages(load_session(folder), folder / "results")
    assert calls == ["first", "second", "second"]


def test_missing_output_and_force_from(toy):
    folder, calls, _ = toy
    out = folder / "results"
    stages.run_stages(load_session(folder), out)
    (out / "b.txt").unlink()
    stages.run_stages(load_session(folder), out)
    assert calls[-1] == "second" and len(calls) == 3
    stages.run_stages(load_session(folder), out, force_from="first")
    assert calls[-2:] == ["first", "second"]


def test_interrupted_stage_keeps_previous_results_and_resumes(toy):
    folder, calls, fail = toy
    out = folder / "results"
    stages.run_stages(load_session(folder), out)
    before = (out / "b.txt").read_text()
    (folder / "platform.csv").write_text("t_s,roll_deg,pitch_deg\n0,2,0\n")
    fail["fail"] = True
    with pytest.raises(KeyboardInterrupt):
        stages.run_stages(load_session(folder), out)
    assert (out / "b.txt").read_text() == before, "the interrupted stage left the old output"
    fail["fail"] = False
    stages.run_stages(load_session(folder), out)
    assert calls == ["first", "second", "first", "second", "second"], "resumes at the interrupted stage"


def test_a_bug_in_a_non_essential_stage_is_reported_and_the_run_goes_on(toy, monkeypatch):
    """An internal error (here AttributeError) in an add-on stage fails that stage only; in an
    essential stage it stops the run (the CLI reports it as an internal error)."""
    folder, calls, _ = toy

    def buggy(ctx):
        raise AttributeError("'NoneType' object has no attribute 'get'")

    first, second = stages.STAGES
    addon = stages.Stage("addon", buggy, lambda s: ["c.txt"], lambda s: [], ("first",), (), ("pipeline.stages",),
                         essential=False)
    monkeypatch.setattr(stages, "STAGES", (first, addon, second))
    outcomes = stages.run_stages(load_session(folder), folder / "results")
    assert [(o.name, o.status) for o in outcomes] == [("first", "ran"), ("addon", "failed"), ("second", "ran")]
    assert outcomes[1].message == "internal error: AttributeError: 'NoneType' object has no attribute 'get'"
    monkeypatch.setattr(stages, "STAGES", (first, stages.Stage(**{**addon.__dict__, "essential": True}), second))
    with pytest.raises(AttributeError):
        stages.run_stages(load_session(folder), folder / "results2")


def test_atomic_write_leaves_no_temporary_and_readable_mode(tmp_path):
    import os
    import stat

    from pipeline.io_utils import write_json_atomic

    target = tmp_path / "out" / "a.json"
    write_json_atomic(target, {"x": float("nan"), "y": 1})
    assert target.read_text().strip().startswith("{") and '"x": null' in target.read_text()
    assert stat.S_IMODE(os.stat(target).st_mode) & 0o044, "group/other can read results"
    assert [p.name for p in target.parent.iterdir()] == ["a.json"]


def test_csv_times_on_a_unix_clock_read_back_exactly(tmp_path):
    """Ten significant digits everywhere, except columns reaching 1e5 (a camera clock counting Unix
    time): those are written exactly, or every frame of a second would read back at one time."""
    import numpy as np
    import pandas as pd

    from pipeline.io_utils import write_csv_atomic

    frame = pd.DataFrame({"t_s": 1_765_770_000.0 + 0.03 * np.arange(4), "theta1_deg": [np.pi, np.nan, 1e-3, 2.0],
                          "status": ["measured", "bridged", "measured", "measured"]})
    frame.loc[1, "t_s"] = np.nan
    write_csv_atomic(tmp_path / "a.csv", frame)
    back = pd.read_csv(tmp_path / "a.csv")
    assert np.array_equal(back["t_s"].to_numpy(), frame["t_s"].to_numpy(), equal_nan=True)
    assert "3.141592654," in (tmp_path / "a.csv").read_text()  # small numbers keep the compact form
    assert back["theta1_deg"].isna().tolist() == [False, True, False, False]


def test_code_version_follows_imports():
    """A stage's code hash covers what its module imports, however deep (no hand-kept lists)."""
    names = {p.relative_to(stages._ROOT).as_posix() for p in stages.code_files(("pipeline.fit",))}
    assert {"pipeline/fit.py", "pipeline/fit_motion.py", "pipeline/model/integrator.py", "pipeline/session.py"} <= names
    assert not any(n.startswith(("pipeline/track", "pipeline/synth")) for n in names)
    report = {p.name for p in stages.code_files(("pipeline.report",))}
    assert "template.html" in report


def test_session_toml_warnings_reach_the_runs_log_and_summary(tmp_path):
    """session.toml is read before the results folder is known; its warnings (an unknown key here)
    still belong in RESULTS/pipeline.log and the run's warning count (sweep 5: stderr only)."""
    from fake_results import write_session
    from pipeline.commands import run_session

    folder = write_session(tmp_path / "s", n_frames=6)
    toml = folder / "session.toml"
    toml.write_text(toml.read_text().replace('[session]\n', '[session]\nfavourite_colour = "red"\n', 1))
    summary = run_session(folder, tmp_path / "out", only="calibrate")
    assert any("favourite_colour" in w for w in summary["warnings"]), summary["warnings"]
    assert "favourite_colour" in (tmp_path / "out" / "pipeline.log").read_text()
