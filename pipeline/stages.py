"""The stage graph: what each stage reads and writes, input hashes, what to re-run.

A stage re-runs when the hash of its inputs changed: the files it reads (small files by
content; frame folders and videos by name, size and modification time, since hashing
gigabytes of frames would cost more than tracking them), the session.toml tables it
depends on, and the source code of the modules it runs. The hash is stored in
``RESULTS/.stages/<stage>.json`` only after every output of the stage has been written
(atomically), so a run stopped halfway leaves the previous results and manifests intact
and the next run resumes at the first stage whose manifest does not match.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd

from calibration.io import CameraCalibration, load_calibration
from pipeline.errors import DataError, InputError
from pipeline.io_utils import write_csv_atomic, write_json_atomic
from pipeline.platform_log import PlatformLog, read_platform_log
from pipeline.session import Session

log = logging.getLogger(__name__)

_ROOT = Path(__file__).resolve().parents[1]
_PACKAGES = ("pipeline", "calibration")  # whose source is part of a stage's code version
_BIG_FILE = 4 * 1024 * 1024  # files larger than this are fingerprinted by size and mtime


@dataclass
class Context:
    """What a stage needs: the session, the results folder, cached upstream artifacts."""

    session: Session
    out: Path
    _cache: dict = field(default_factory=dict)

    def calibrations(self) -> dict[str, CameraCalibration]:
        """The calibrations the angles are computed with, the contract's calibration/<camera>.json: the
        refine stage's (every stage after it)."""
        return self._load_calibrations("calibrations", "calibration")

    def board_calibrations(self) -> dict[str, CameraCalibration]:
        """The calibrate stage's board calibrations, calibration/board/ (what track and refine read)."""
        return self._load_calibrations("board_calibrations", "calibration/board")

    def _load_calibrations(self, key: str, folder: str) -> dict[str, CameraCalibration]:
        if key not in self._cache:
            self._cache[key] = {cam.name: load_calibration(self.out / folder / f"{cam.name}.json")
                                for cam in self.session.cameras}
        return self._cache[key]

    def csv(self, name: str) -> pd.DataFrame:
        path = self.out / name
        if not path.exists():
            raise DataError(f"{path}: missing; run the stage that writes it first")
        return pd.read_csv(path)

    def json(self, name: str) -> dict:
        path = self.out / name
        if not path.exists():
            raise DataError(f"{path}: missing; run the stage that writes it first")
        return json.loads(path.read_text(encoding="utf-8"))

    def platform_log(self) -> PlatformLog | None:
        if "platform_log" not in self._cache:
            path = self.session.platform.log
            self._cache["platform_log"] = read_platform_log(path) if path is not None else None
        return self._cache["platform_log"]


@dataclass(frozen=True)
class Stage:
    """One stage: its name, what it reads (files, toml tables, code), what it writes."""

    name: str
    run: Callable[[Context], None]
    outputs: Callable[[Session], list[str]]  # paths relative to the results folder
    input_files: Callable[[Session], list[Path]]  # session inputs (frames, logs, images)
    upstream: tuple[str, ...]  # stages whose outputs it reads
    config_tables: tuple[str, ...]  # session.toml tables it depends on
    modules: tuple[str, ...]  # the modules it runs; everything they import from this project is hashed too
    essential: bool = True  # a failing non-essential stage is reported and the run goes on


# ---------------------------------------------------------------------------- stage bodies
def _run_calibrate(ctx: Context) -> None:
    from calibration import calibrate_camera
    from calibration.io import save_calibration
    from pipeline.frames import calibration_for_frames

    for cam in ctx.session.cameras:
        cal = calibrate_camera(ctx.session, cam)
        cal.camera = cam.name
        cal = calibration_for_frames(cam, cal, ctx.session.frame_interval_s)
        save_calibration(cal, ctx.out / "calibration" / "board" / f"{cam.name}.json")
        log.info("calibrated %s: reprojection RMS %.3f px", cam.name, cal.rms_px)


def _run_track(ctx: Context) -> None:
    from pipeline.track import track_session

    tracks = track_session(ctx.session, ctx.board_calibrations())
    write_csv_atomic(ctx.out / "tracks.csv", tracks)


def _run_refine(ctx: Context) -> None:
    from calibration.io import save_calibration
    from calibration.refine import refine_extrinsics

    result = refine_extrinsics(ctx.session, ctx.csv("tracks.csv"), ctx.board_calibrations(), ctx.platform_log())
    for name, cal in result.calibrations.items():
        save_calibration(cal, ctx.out / "calibration" / f"{name}.json")  # the contract's "calibration used"


def _run_align(ctx: Context) -> None:
    from pipeline.align import estimate_alignment

    result = estimate_alignment(ctx.session, ctx.csv("tracks.csv"), ctx.calibrations(), ctx.platform_log())
    write_json_atomic(ctx.out / "alignment.json", result.to_json())


def _run_reconstruct(ctx: Context) -> None:
    from pipeline.reconstruct import reconstruct

    rec = reconstruct(ctx.session, ctx.csv("tracks.csv"), ctx.calibrations(), ctx.platform_log(),
                      ctx.json("alignment.json"))
    write_csv_atomic(ctx.out / "angles.csv", rec.angles)
    write_csv_atomic(ctx.out / "aligned.csv", rec.aligned)


def _run_fit(ctx: Context) -> None:
    from pipeline.fit import fit_session

    result = fit_session(ctx.session, ctx.csv("aligned.csv"), ctx.platform_log(), ctx.json("alignment.json"))
    write_csv_atomic(ctx.out / "simulation.csv", result.simulation)
    if getattr(result, "residuals", None) is not None:
        write_csv_atomic(ctx.out / "residuals.csv", result.residuals)
    write_json_atomic(ctx.out / "fit.json", result.to_json())


def _run_error_budget(ctx: Context) -> None:
    from pipeline.error_budget import estimate_error_budget

    write_json_atomic(ctx.out / "error_budget.json", estimate_error_budget(ctx.session, ctx.out))


def _run_recording(ctx: Context) -> None:
    from pipeline.rerun_log import write_recording

    write_recording(ctx.session, ctx.out, ctx.out / "recording.rrd")


def _run_report(ctx: Context) -> None:
    from pipeline.report import write_report

    write_report(ctx.session, ctx.out, ctx.out / "report.html")


# ------------------------------------------------------------------------ stage inputs
def _calibration_files(s: Session) -> list[Path]:
    files = []
    for cam in s.cameras:
        for p in (cam.calibration, cam.intrinsics_images, cam.extrinsics_image):
            if p is not None:
                files.append(p)
    return files


def _frame_files(s: Session) -> list[Path]:
    return [p for cam in s.cameras for p in (cam.source, cam.timestamps) if p is not None]


def _log_files(s: Session) -> list[Path]:
    return [s.platform.log] if s.platform.log is not None else []


def _none(s: Session) -> list[Path]:
    return []


STAGES: tuple[Stage, ...] = (
    Stage("calibrate", _run_calibrate, lambda s: [f"calibration/board/{c.name}.json" for c in s.cameras],
          _calibration_files, (), ("camera", "calibration"), ("calibration",)),
    Stage("track", _run_track, lambda s: ["tracks.csv"], _frame_files, ("calibrate",),
          ("session", "rig", "camera", "marker"), ("pipeline.track",)),
    Stage("refine", _run_refine, lambda s: [f"calibration/{c.name}.json" for c in s.cameras], _log_files,
          ("calibrate", "track"), ("session", "rig", "camera", "marker", "platform", "calibration"),
          ("calibration.refine",)),
    Stage("align", _run_align, lambda s: ["alignment.json"], _log_files, ("refine", "track"),
          ("rig", "marker", "platform", "alignment"), ("pipeline.align",)),
    Stage("reconstruct", _run_reconstruct, lambda s: ["angles.csv", "aligned.csv"], _log_files,
          ("refine", "track", "align"), ("session", "rig", "marker", "platform"), ("pipeline.reconstruct",)),
    Stage("fit", _run_fit, lambda s: ["fit.json", "simulation.csv"], _log_files, ("reconstruct", "align"),
          ("rig", "antiswing", "simulation", "fit", "platform"), ("pipeline.fit",)),
    Stage("error_budget", _run_error_budget, lambda s: ["error_budget.json"], _frame_files,
          ("refine", "track", "reconstruct", "fit"), ("session", "rig", "camera", "marker"),
          ("pipeline.error_budget",), essential=False),
    Stage("recording", _run_recording, lambda s: ["recording.rrd"], _frame_files,
          ("refine", "track", "reconstruct", "fit", "align"), ("session", "rig", "camera", "marker"),
          ("pipeline.rerun_log",), essential=False),
    Stage("report", _run_report, lambda s: ["report.html"], _none,
          ("refine", "track", "align", "reconstruct", "fit", "error_budget"), ("session", "rig"),
          ("pipeline.report",)),
)
STAGE_NAMES = tuple(s.name for s in STAGES)


# ------------------------------------------------------------------------------ hashing
def _fingerprint(path: Path, h) -> None:
    """Feed one input path (file or folder) into the hash ``h``."""
    if path.is_dir():
        for child in sorted(p for p in path.rglob("*") if p.is_file()):
            _fingerprint(child, h)
        return
    h.update(str(path).encode())
    if not path.exists():
        h.update(b"<missing>")
        return
    st = path.stat()
    if st.st_size > _BIG_FILE or path.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    else:
        h.update(path.read_bytes())


def _module_file(name: str) -> Path | None:
    """The source file of a project module or package (None for third-party ones)."""
    base = _ROOT.joinpath(*name.split("."))
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def _project_imports(path: Path) -> set[str]:
    """Dotted names of the pipeline/calibration modules that ``path`` imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return {n for n in names if n.split(".")[0] in _PACKAGES}


@functools.lru_cache(maxsize=None)
def code_files(roots: tuple[str, ...]) -> tuple[Path, ...]:
    """Every project source file the root modules import, directly or not (the code version)."""
    seen: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        path = _module_file(name)
        if name in seen or path is None:
            continue
        seen[name] = path
        if path.name == "__init__.py":  # a package's templates are code too
            seen.update({f"{name}/{p.name}": p for p in path.parent.glob("*.html")})
        todo += sorted(_project_imports(path))
        todo += [name.rsplit(".", 1)[0]] if "." in name else []
    return tuple(sorted(set(seen.values())))


def _code_hash(modules: tuple[str, ...], h) -> None:
    for path in code_files(modules):
        h.update(path.relative_to(_ROOT).as_posix().encode())
        h.update(path.read_bytes())


def stage_hash(stage: Stage, session: Session, out: Path) -> str:
    """Hash of everything the stage reads: input files, config tables, code, upstream outputs."""
    h = hashlib.sha256()
    h.update(stage.name.encode())
    config = {t: session.raw.get(t) for t in stage.config_tables}
    h.update(json.dumps(config, sort_keys=True, default=str).encode())
    for path in stage.input_files(session):
        _fingerprint(path, h)
    _code_hash(stage.modules, h)
    for name in stage.upstream:
        manifest = _manifest_path(out, name)
        h.update(manifest.read_bytes() if manifest.exists() else b"<not run>")
    return h.hexdigest()


def _manifest_path(out: Path, name: str) -> Path:
    return out / ".stages" / f"{name}.json"


def is_current(stage: Stage, session: Session, out: Path, digest: str) -> bool:
    manifest = _manifest_path(out, stage.name)
    if not manifest.exists():
        return False
    try:
        recorded = json.loads(manifest.read_text()).get("hash")
    except (OSError, json.JSONDecodeError):
        return False
    return recorded == digest and all((out / o).exists() for o in stage.outputs(session))


# ------------------------------------------------------------------------------ running
@dataclass
class StageOutcome:
    name: str
    status: str  # ran | skipped | failed
    seconds: float = 0.0
    message: str = ""


def stage_by_name(name: str) -> Stage:
    for stage in STAGES:
        if stage.name == name:
            return stage
    raise KeyError(name)


def run_stages(session: Session, out: Path, until: str | None = None, force_from: str | None = None,
               only: str | None = None) -> list[StageOutcome]:
    """Run the stage graph up to ``until`` (default: all).

    A stage runs when its input hash changed, when it is ``force_from`` or after it, or
    when it is ``only`` (then the stages before it run only if they are out of date).
    Raises the first stage's InputError after recording the outcomes so far.
    """
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(session=session, out=out)
    forced = False
    outcomes: list[StageOutcome] = []
    for stage in STAGES:
        forced = forced or stage.name in (force_from, only)
        digest = stage_hash(stage, session, out)
        if not forced and is_current(stage, session, out, digest):
            outcomes.append(StageOutcome(stage.name, "skipped", message="inputs unchanged"))
            log.info("stage %-12s up to date (inputs unchanged)", stage.name)
        else:
            outcomes.append(_run_guarded(stage, ctx, digest))
        if stage.name in (until, only):
            break
    return outcomes


def _run_guarded(stage: Stage, ctx: Context, digest: str) -> StageOutcome:
    """Run a stage; a non-essential one that fails is logged and reported, not raised."""
    if stage.essential:
        return _run_one(stage, ctx, digest)
    try:
        return _run_one(stage, ctx, digest)
    except InputError as exc:
        log.warning("stage %s failed, the run goes on without it: %s", stage.name, exc)
        return StageOutcome(stage.name, "failed", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a bug in an add-on stage must not cost the outputs after it
        log.debug("stage %s: internal error", stage.name, exc_info=True)
        message = f"internal error: {type(exc).__name__}: {exc}"
        log.warning("stage %s failed, the run goes on without it: %s (run with -v for the traceback)",
                    stage.name, message)
        return StageOutcome(stage.name, "failed", message=message)


def _run_one(stage: Stage, ctx: Context, digest: str) -> StageOutcome:
    log.info("stage %-12s running", stage.name)
    start = time.perf_counter()
    stage.run(ctx)
    seconds = time.perf_counter() - start
    write_json_atomic(_manifest_path(ctx.out, stage.name),
                      {"stage": stage.name, "hash": digest, "seconds": round(seconds, 3),
                       "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "outputs": stage.outputs(ctx.session)})
    log.info("stage %-12s done in %.1f s", stage.name, seconds)
    return StageOutcome(stage.name, "ran", seconds)
