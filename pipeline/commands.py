"""What each CLI command does, in terms of the stage functions (no argument parsing here)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from pipeline.errors import DataError, InputError
from pipeline.io_utils import write_json_atomic
from pipeline.session import Session, load_session

log = logging.getLogger("pipeline")


class _WarningCounter(logging.Handler):
    """Collects the warnings of a run for the summary at its end."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


class _Held(logging.Handler):
    """Keeps the records of a step that runs before the results folder (and its log file) is known."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def results_dir(session: Session, out: Path | None) -> Path:
    return Path(out) if out is not None else session.path / "results"


STAGE_FAILED = 7  # exit code of a run whose non-essential stage failed (docs/cli.md)


def _writable(out: Path, default: bool) -> None:
    """Create the results folder; an InputError naming it (and --out, for the default one) if it cannot be written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        hint = " (the session's own results folder: give another with --out DIR)" if default else ""
        raise InputError(f"{out}: cannot write the results there: {exc.strerror or exc}{hint}") from None


def run(session_path: Path, out: Path | None, from_stage: str | None = None, only: str | None = None) -> int:
    """Run the stages of one session and log a summary; returns the exit code: 0, or STAGE_FAILED when a
    non-essential stage failed (the others ran; its output is missing), so a script sees it."""
    summary = run_session(session_path, out, from_stage=from_stage, only=only)
    _log_summary(summary)
    failed = [s["name"] for s in summary["stages"] if s["status"] == "failed"]
    if failed:
        log.error("%s: stage(s) %s failed (the summary says why); their outputs are missing",
                  summary["results"], ", ".join(failed))
        return STAGE_FAILED
    return 0


def run_session(session_path: Path, out: Path | None = None, from_stage: str | None = None,
                only: str | None = None) -> dict:
    """Run one session's stages; returns a summary dict (stages, results folder, warnings).

    Input errors propagate as InputError; the log file RESULTS/pipeline.log gets everything.
    """
    from pipeline.stages import run_stages

    root = logging.getLogger()
    held = _Held()  # session.toml's warnings (unknown keys, ...) belong in the run's log and summary too
    root.addHandler(held)
    try:
        session = load_session(session_path)
    finally:
        root.removeHandler(held)
    default = out is None
    out = results_dir(session, out)
    _writable(out, default)
    write_json_atomic(out / ".stages" / "session.json", {"session": str(session.path.resolve())})
    counter = _WarningCounter()
    file_handler = logging.FileHandler(out / "pipeline.log", encoding="utf-8")
    file_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    for handler in (counter, file_handler):
        for record in held.records:
            if record.levelno >= handler.level:
                handler.handle(record)
        root.addHandler(handler)
    try:
        outcomes = run_stages(session, out, force_from=from_stage, only=only)
    finally:
        root.removeHandler(counter)
        root.removeHandler(file_handler)
        file_handler.close()
    return {"session": session.name, "path": str(session.path), "results": str(out),
            "stages": [o.__dict__ for o in outcomes], "warnings": counter.messages}


def _log_summary(summary: dict) -> None:
    log.info("summary for session '%s':", summary["session"])
    for stage in summary["stages"]:
        extra = f" ({stage['message']})" if stage["message"] and stage["status"] != "ran" else ""
        took = f" {stage['seconds']:.1f} s" if stage["status"] == "ran" else ""
        log.info("  %-12s %s%s%s", stage["name"], stage["status"], took, extra)
    log.info("  results in %s", summary["results"])
    if summary["warnings"]:
        log.info("  %d warning(s); the first: %s", len(summary["warnings"]), summary["warnings"][0])


def _session_of_results(results: Path) -> tuple[Session, Path]:
    """A results folder knows its session (.stages/session.json); a session folder is accepted too."""
    results = Path(results)
    if (results / "session.toml").exists():
        session = load_session(results)
        return session, session.path / "results"
    marker = results / ".stages" / "session.json"
    if not marker.exists():
        raise DataError(f"{results}: not a results folder of `python -m pipeline run` (no .stages/session.json)")
    return load_session(Path(json.loads(marker.read_text())["session"])), results


def report(results: Path) -> int:
    from pipeline.report import write_report

    session, out = _session_of_results(results)
    write_report(session, out, out / "report.html")
    log.info("report written to %s", out / "report.html")
    return 0


def view(results: Path) -> int:
    from pipeline.rerun_log import view_recording

    _, out = _session_of_results(results)
    return view_recording(out)


def simulate(session_path: Path, out: Path | None, use_platform_log: bool) -> int:
    from pipeline.platform_log import read_platform_log
    from pipeline.simulate import simulate_session, write_simulation_csv

    session = load_session(session_path, require_recording=False)
    platform_log = None
    if use_platform_log:
        if session.platform.log is None:
            raise InputError(f"{session.toml_path}: --platform-log given but [platform].log is not set")
        platform_log = read_platform_log(session.platform.log)
    path = Path(out) if out is not None else session.path / "results" / "simulation.csv"
    write_simulation_csv(simulate_session(session, platform_log), path)
    log.info("simulation written to %s", path)
    return 0


def studies(out: Path) -> int:
    from pipeline.studies import run_studies

    table = run_studies(Path(out))
    log.info("studies written to %s (%d rows in the metrics table)", out, len(table))
    return 0


def synth(scenario: Path, out: Path) -> int:
    from pipeline.synth import synthesize

    path = synthesize(Path(scenario), Path(out))
    log.info("synthetic session written to %s", path)
    return 0


def batch(sessions: list[Path], workers: int, scheduler: str | None, out: Path) -> int:
    from pipeline.batch import run_campaign

    table = run_campaign(sessions, Path(out), workers=workers, scheduler=scheduler)
    failed = int((table["status"] != "ok").sum())
    log.info("campaign of %d runs: %d ok, %d failed; table in %s", len(table), len(table) - failed, failed, out)
    return 6 if failed else 0
