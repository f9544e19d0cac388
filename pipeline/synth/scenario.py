"""Scenario files (TOML) for the synthetic rig: a session.toml-like description plus [synth].

The session part ([session], [rig], [antiswing], [alignment], [calibration.board],
[[marker]], [simulation], [fit]) is validated by :mod:`pipeline.session` exactly as a
session.toml is; the generator itself adds [[camera]] and [platform]. [synth] is
checked here. Every key, unit and default: docs/synth.md. Errors are one-line
:class:`SessionError` messages naming the file and the dotted key.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import logging
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import SessionError
from pipeline.session import Session, parse_session
from pipeline.synth.render import Imaging

log = logging.getLogger(__name__)

VIDEO_FORMATS = {"mp4": "mp4v", "avi": "MJPG", "mkv": "FFV1"}  # extension -> fourcc (stack-notes: no H.264)
FRAME_FORMATS = ("png", *VIDEO_FORMATS)

# Imaging keys: kind for validation (field names and defaults come from Imaging itself).
_IMAGING_KINDS = {
    "exposure_s": "nonneg", "substeps": "posint", "supersample": "posint", "read_noise_dn": "nonneg",
    "shot_noise_dn": "nonneg", "psf_sigma_px": "nonneg", "vignetting": "unit", "ambient": "unit",
    "texture_contrast": "nonneg", "background_dn": "nonneg", "cable_width_px": "posint", "cable_darkness": "unit",
}


@dataclass(frozen=True)
class SynthCamera:
    """One synthetic camera: intrinsics (px), distortion (5,), world pose, output and timing."""

    name: str
    image_size: tuple[int, int]  # width, height
    focal_px: np.ndarray  # (2,) fx, fy
    principal_px: np.ndarray  # (2,) cx, cy
    dist: np.ndarray  # (5,) k1 k2 p1 p2 k3
    position_m: np.ndarray  # (3,) world
    look_at_m: np.ndarray  # (3,) world
    up: np.ndarray  # (3,) world direction that appears up in the image
    gray: bool
    format: str  # png | mp4 | avi | mkv
    phase_s: float  # time of frame 0 on the camera clock
    timestamp_jitter_s: float  # std of each frame's time about k * frame_interval_s + phase_s
    drop_probability: float
    imaging: Imaging

    @property
    def needs_timestamps(self) -> bool:
        return self.phase_s != 0.0 or self.timestamp_jitter_s > 0.0 or self.drop_probability > 0.0


@dataclass(frozen=True)
class PlatformLogSpec:
    """The platform log on its own clock: t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera."""

    rate_hz: float = 200.0
    offset_s: float = 0.0
    drift_ppm: float = 0.0
    noise_deg: float = 0.01
    margin_s: float = 2.0  # the log covers the camera record by this much on both sides


@dataclass(frozen=True)
class Occlusion:
    camera: str
    marker: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class WorldBoard:
    """The extrinsics board's world pose: inner corner (0, 0) and the unit corner axes (3,) each."""

    origin_m: np.ndarray
    x_axis: np.ndarray
    y_axis: np.ndarray


@dataclass(frozen=True)
class Scenario:
    path: Path
    session_raw: dict  # session.toml content to write (with [[camera]] and [platform] filled in)
    session: Session  # the same, validated
    seed: int
    duration_s: float
    board_poses: int
    calib_format: str  # png | jpg
    cameras: tuple[SynthCamera, ...]
    world_board: WorldBoard
    platform_log: PlatformLogSpec | None
    occlusions: tuple[Occlusion, ...]
    raw: dict  # the whole scenario as parsed


class _Table:
    """Reads one TOML table; errors and warnings name the file and the dotted key."""

    def __init__(self, file: Path, data, label: str):
        if not isinstance(data, dict):
            raise SessionError(f"{file}: key '{label}': must be a table")
        self.file, self.data, self.label, self.used = file, data, label, set()

    def fail(self, key: str, what: str) -> SessionError:
        return SessionError(f"{self.file}: key '{self.label}.{key}': {what}")

    def get(self, key: str, kind, default=None, required: bool = False):
        self.used.add(key)
        if key not in self.data:
            if required:
                raise self.fail(key, "missing required key")
            return default
        return _check(self, key, kind, self.data[key])

    def sub(self, key: str) -> "_Table":
        self.used.add(key)
        return _Table(self.file, self.data.get(key, {}), f"{self.label}.{key}")

    def warn_unknown(self, extra_known=()) -> None:
        known = self.used | set(extra_known)
        for key in self.data:
            if key not in known:
                close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                log.warning("%s: unknown key '%s.%s' ignored%s", self.file, self.label, key, hint)


def _number(t: _Table, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise t.fail(key, f"must be a finite number, got {v!r}")
    return float(v)


def _check(t: _Table, key: str, kind, v):
    if isinstance(kind, tuple) and kind[0] == "vec":
        if not isinstance(v, list) or len(v) != kind[1]:
            raise t.fail(key, f"must be a list of {kind[1]} numbers, got {v!r}")
        return np.array([_number(t, key, x) for x in v])
    if isinstance(kind, tuple) and kind[0] == "choice":
        if v not in kind[1]:
            raise t.fail(key, f"must be one of {', '.join(map(str, kind[1]))}, got {v!r}")
        return v
    if kind in ("str", "bool"):
        if not isinstance(v, {"str": str, "bool": bool}[kind]):
            raise t.fail(key, f"must be a {'string' if kind == 'str' else 'true or false'}, got {v!r}")
        return v
    if kind in ("int", "posint"):
        if isinstance(v, bool) or not isinstance(v, int) or (kind == "posint" and v < 1):
            raise t.fail(key, f"must be {'a positive' if kind == 'posint' else 'an'} integer, got {v!r}")
        return v
    x = _number(t, key, v)
    limits = {"num": (-math.inf, math.inf), "pos": (0.0, math.inf), "nonneg": (0.0, math.inf),
              "unit": (0.0, 1.0)}[kind]
    if x < limits[0] or x > limits[1] or (kind == "pos" and x == 0):
        raise t.fail(key, f"must be {'positive' if kind == 'pos' else 'within ' + str(limits)}, got {x:g}")
    return x


def _imaging(t: _Table, base: Imaging) -> Imaging:
    """Imaging keys of table t over ``base``."""
    values = {f.name: t.get(f.name, _IMAGING_KINDS[f.name], getattr(base, f.name))
              for f in dataclasses.fields(Imaging)}
    return Imaging(**values)


def _camera(t: _Table, imaging: Imaging) -> SynthCamera:
    size = t.get("image_size", ("vec", 2), required=True)
    if np.any(size < 16) or np.any(size != np.round(size)):
        raise t.fail("image_size", f"must be two integers >= 16 (width, height), got {size.tolist()}")
    w, h = int(size[0]), int(size[1])
    focal = t.get("focal_px", ("vec", 2), required=True)
    if np.any(focal <= 0):
        raise t.fail("focal_px", "must be positive")
    cam = SynthCamera(
        name=t.get("name", "str", required=True), image_size=(w, h), focal_px=focal,
        principal_px=t.get("principal_px", ("vec", 2), np.array([(w - 1) / 2, (h - 1) / 2])),
        dist=t.get("dist", ("vec", 5), np.zeros(5)), position_m=t.get("position_m", ("vec", 3), required=True),
        look_at_m=t.get("look_at_m", ("vec", 3), required=True), up=t.get("up", ("vec", 3), np.array([0, 0, 1.0])),
        gray=t.get("color", ("choice", ("bgr", "gray")), "bgr") == "gray",
        format=t.get("format", ("choice", FRAME_FORMATS), "png"), phase_s=t.get("phase_s", "num", 0.0),
        timestamp_jitter_s=t.get("timestamp_jitter_s", "nonneg", 0.0),
        drop_probability=t.get("drop_probability", "unit", 0.0), imaging=_imaging(t, imaging),
    )
    if np.linalg.norm(cam.look_at_m - cam.position_m) < 1e-6:
        raise t.fail("look_at_m", "must differ from position_m")
    if np.linalg.norm(np.cross(cam.look_at_m - cam.position_m, cam.up)) < 1e-6:
        raise t.fail("up", "must not be parallel to the viewing direction")
    t.warn_unknown()
    return cam


def _world_board(t: _Table) -> WorldBoard:
    x = t.get("x_axis", ("vec", 3), np.array([1.0, 0.0, 0.0]))
    y = t.get("y_axis", ("vec", 3), np.array([0.0, 0.0, -1.0]))
    nx, ny = np.linalg.norm(x), np.linalg.norm(y)
    if nx == 0 or ny == 0 or abs(x @ y) / (nx * ny) > 1e-6:
        raise t.fail("y_axis", "x_axis and y_axis must be non-zero and perpendicular")
    board = WorldBoard(t.get("origin_m", ("vec", 3), required=True), x / nx, y / ny)
    t.warn_unknown()
    return board


def _platform_log(t: _Table) -> PlatformLogSpec:
    d = PlatformLogSpec()
    spec = PlatformLogSpec(t.get("rate_hz", "pos", d.rate_hz), t.get("offset_s", "num", d.offset_s),
                           t.get("drift_ppm", "num", d.drift_ppm), t.get("noise_deg", "nonneg", d.noise_deg),
                           t.get("margin_s", "nonneg", d.margin_s))
    t.warn_unknown()
    return spec


def _list_of_tables(t: _Table, key: str) -> list:
    t.used.add(key)
    items = t.data.get(key, [])
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise t.fail(key, f"must be an array of tables [[{t.label}.{key}]]")
    return items


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML (see docs/synth.md)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SessionError(f"{path}: scenario file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SessionError(f"{path}: not a readable TOML scenario ({exc})") from None
    for key in ("camera", "platform"):
        if key in raw:
            raise SessionError(f"{path}: key '{key}': written by the generator; describe it under [synth]")
    if "synth" not in raw:
        raise SessionError(f"{path}: key 'synth': missing required table [synth]")
    s = _Table(path, raw["synth"], "synth")
    imaging = _imaging(s.sub("imaging"), Imaging())
    s.sub("imaging").warn_unknown(_IMAGING_KINDS)
    cams = [_camera(_Table(path, c, f"synth.camera[{i}]"), imaging) for i, c in enumerate(_list_of_tables(s, "camera"))]
    if not cams:
        raise s.fail("camera", "at least one [[synth.camera]] is required")
    if len({c.name for c in cams}) != len(cams):
        raise s.fail("camera", "camera names must be unique")
    log_spec = _platform_log(s.sub("platform_log")) if "platform_log" in s.data else None
    seed = s.get("seed", "int", 0)
    board_poses = s.get("board_poses", "posint", 14)
    if not 4 <= board_poses <= 40:
        raise s.fail("board_poses", f"must be between 4 and 40, got {board_poses}")
    world_board = _world_board(s.sub("world_board"))
    calib_format = s.get("calib_format", ("choice", ("png", "jpg")), "png")
    duration = s.get("duration_s", "pos", None)
    occlusions = tuple(_occlusion(_Table(path, o, f"synth.occlusion[{i}]"))
                       for i, o in enumerate(_list_of_tables(s, "occlusion")))
    s.warn_unknown()
    session_raw = _session_part(raw, cams, calib_format, world_board, log_spec is not None)
    session = parse_session(session_raw, path.parent, path)
    _check_references(s, session, cams, occlusions)
    if session.board.type != "chessboard":
        raise SessionError(f"{path}: key 'calibration.board.type': the generator renders chessboards only")
    return Scenario(path=path, session_raw=session_raw, session=session, seed=seed,
                    duration_s=duration if duration is not None else session.simulation.duration_s,
                    board_poses=board_poses, calib_format=calib_format, cameras=tuple(cams),
                    world_board=world_board, platform_log=log_spec, occlusions=occlusions, raw=raw)


def _occlusion(t: _Table) -> Occlusion:
    occ = Occlusion(t.get("camera", "str", required=True), t.get("marker", "str", required=True),
                    t.get("start_s", "num", required=True), t.get("end_s", "num", required=True))
    if occ.end_s <= occ.start_s:
        raise t.fail("end_s", "must be after start_s")
    t.warn_unknown()
    return occ


def _check_references(s: _Table, session: Session, cams, occlusions) -> None:
    names = {c.name for c in cams}
    markers = {m.name for m in session.markers}
    for i, occ in enumerate(occlusions):
        if occ.camera not in names:
            raise SessionError(f"{s.file}: key 'synth.occlusion[{i}].camera': no camera '{occ.camera}'")
        if occ.marker not in markers:
            raise SessionError(f"{s.file}: key 'synth.occlusion[{i}].marker': no marker '{occ.marker}'")


def camera_files(cam: SynthCamera, calib_format: str, board: WorldBoard) -> dict:
    """The [[camera]] table the generator writes for ``cam`` (paths relative to the session)."""
    source = cam.name if cam.format == "png" else f"{cam.name}.{cam.format}"
    table = {"name": cam.name, "source": source, "exposure_s": cam.imaging.exposure_s,
             "intrinsics_images": f"calib/{cam.name}/", "extrinsics_image": f"calib/{cam.name}_world.{calib_format}",
             "board_origin_m": board.origin_m.tolist(), "board_x_axis": board.x_axis.tolist(),
             "board_y_axis": board.y_axis.tolist()}
    if cam.needs_timestamps:
        table["timestamps"] = f"{cam.name}/timestamps.csv" if cam.format == "png" else f"{cam.name}_timestamps.csv"
    return table


def _session_part(raw: dict, cams, calib_format: str, board: WorldBoard, with_log: bool) -> dict:
    """The scenario without [synth], with the [[camera]] tables and [platform] filled in."""
    session = copy.deepcopy({k: v for k, v in raw.items() if k != "synth"})
    session["camera"] = [camera_files(c, calib_format, board) for c in cams]
    if with_log:
        session["platform"] = {"log": "platform.csv", "clock": "platform"}
    return session
