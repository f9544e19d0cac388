"""session.toml (contract v1, docs/session-format.md) read once into validated dataclasses.

Every key, its unit and its default is listed in ``_SCHEMA`` below and documented in
docs/session-keys.md (a test checks that the two agree). A missing required key or an
impossible value raises :class:`SessionError` naming the file and the dotted key; an
unknown key logs a warning naming the closest known key.
"""

from __future__ import annotations

import difflib
import logging
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import SessionError
from pipeline.session_interval import frame_interval
from pipeline.session_schema import ANGLES, TOP_TABLES, _Reader

log = logging.getLogger(__name__)


# Table 1 of the paper: roll amplitude (deg), pitch amplitude (deg), roll period (s), pitch period (s)
SEA_STATES = {4: (5.0, 1.0, 14.8, 6.0), 5: (9.0, 2.0, 14.8, 6.0), 6: (13.0, 3.0, 14.8, 6.0)}


@dataclass(frozen=True)
class Damping:
    """Viscous damping on each angle's absolute rate (N m s / rad)."""

    theta1: float = 0.0
    psi1: float = 0.0
    theta2: float = 0.0
    psi2: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.theta1, self.psi1, self.theta2, self.psi2])


@dataclass(frozen=True)
class Pulleys:
    """Auxiliary-cable pulleys in the ship frame S (m), each (3,)."""

    C: np.ndarray
    J: np.ndarray
    Q: np.ndarray


@dataclass(frozen=True)
class Rig:
    hook_mass_kg: float  # m1
    main_cable_m: float  # L1
    suspension_point_m: np.ndarray  # A in S, (3,)
    payload_mass_kg: float | None = None  # m2; None for a single pendulum
    link_cable_m: float | None = None  # L2; None for a single pendulum
    gravity_m_s2: float = 9.81
    damping: Damping = field(default_factory=Damping)
    pulleys: Pulleys | None = None

    @property
    def is_double(self) -> bool:
        return self.link_cable_m is not None


@dataclass(frozen=True)
class AntiSwing:
    enabled: bool = False
    k_l: float = 0.1  # s/rad
    pretension_n: float = 0.0
    max_tension_n: float = 200.0
    law: str = "paper"  # "paper" (as printed) or "symmetric"


@dataclass(frozen=True)
class Platform:
    log: Path | None = None
    clock: str = "platform"


@dataclass(frozen=True)
class Alignment:
    method: str = "auto"  # auto | manual
    offset_s: float = 0.0
    drift_ppm: float = 0.0
    search_s: float = 20.0


@dataclass(frozen=True)
class Board:
    type: str = "chessboard"  # chessboard | charuco
    inner_corners: tuple[int, int] = (9, 6)  # columns, rows
    square_m: float = 0.025
    dictionary: str = "DICT_5X5_100"
    marker_m: float | None = None


@dataclass(frozen=True)
class Camera:
    name: str
    source: Path  # folder of frame_NNNNNN.png or a video file
    timestamps: Path | None  # resolved default; None when no file exists
    exposure_s: float | None = None
    calibration: Path | None = None
    intrinsics_images: Path | None = None
    extrinsics_image: Path | None = None
    board_origin_m: np.ndarray | None = None
    board_x_axis: np.ndarray | None = None
    board_y_axis: np.ndarray | None = None


@dataclass(frozen=True)
class Marker:
    name: str
    role: str  # hook | payload | pivot | platform
    appearance: str  # color | bright
    radius_m: float
    bgr: tuple[int, int, int] | None = None
    position_m: np.ndarray | None = None  # ship frame, platform markers only


@dataclass(frozen=True)
class Excitation:
    """roll = A_r sin(2 pi t / T_r), pitch = A_p sin(2 pi t / T_p) (deg, s)."""

    roll_amplitude_deg: float = 0.0
    pitch_amplitude_deg: float = 0.0
    roll_period_s: float = 14.8
    pitch_period_s: float = 6.0
    sea_state: int | None = None

    @property
    def is_zero(self) -> bool:
        return self.roll_amplitude_deg == 0.0 and self.pitch_amplitude_deg == 0.0


@dataclass(frozen=True)
class Simulation:
    initial_deg: np.ndarray = field(default_factory=lambda: np.zeros(4))  # theta1, psi1, theta2, psi2
    initial_rate_deg_s: np.ndarray = field(default_factory=lambda: np.zeros(4))
    duration_s: float = 60.0
    excitation: Excitation = field(default_factory=Excitation)
    stated: tuple[str, ...] = ()  # the keys session.toml gives (the fit uses only a stated start state)


FIT_FREE_GROUPS = ("damping", "k_l", "pretension", "initial_state", "cable_lengths", "time_offset")


@dataclass(frozen=True)
class Fit:
    free: tuple[str, ...] = ("damping", "k_l", "initial_state")
    window_s: tuple[float, float] | None = None  # None: the whole record


@dataclass(frozen=True)
class Session:
    path: Path  # the session folder
    toml_path: Path
    name: str
    frame_interval_s: float
    notes: str
    rig: Rig
    antiswing: AntiSwing
    platform: Platform
    alignment: Alignment
    board: Board
    cameras: tuple[Camera, ...]
    markers: tuple[Marker, ...]
    simulation: Simulation
    fit: Fit
    raw: dict  # the parsed TOML, for hashing config keys per stage

    def marker(self, role: str) -> Marker | None:
        """The first marker with this role, or None."""
        return next((m for m in self.markers if m.role == role), None)

    def markers_with_role(self, role: str) -> tuple[Marker, ...]:
        return tuple(m for m in self.markers if m.role == role)


def load_session(path: str | Path, require_recording: bool = True) -> Session:
    """Read SESSION/session.toml (or a path to the toml itself) into a validated Session.

    ``require_recording=False`` (for ``simulate``) accepts a session with no [[camera]]
    and no hook marker: the model needs only [rig], [antiswing] and [simulation].
    """
    path = Path(path)
    toml_path = path if path.suffix == ".toml" else path / "session.toml"
    folder = toml_path.parent
    try:
        raw = tomllib.loads(toml_path.read_text(encoding="utf-8-sig"))  # -sig: a Windows editor's BOM is no TOML error
    except FileNotFoundError:
        raise SessionError(f"{toml_path}: no session.toml here") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionError(f"{toml_path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SessionError(f"{toml_path}: not valid TOML ({exc})") from None
    return _build(raw, folder, toml_path, require_recording)


def parse_session(raw: dict, folder: Path, toml_path: Path) -> Session:
    """Validate an already-parsed session dict (e.g. the session part of a synthetic
    scenario); relative paths resolve against ``folder``, errors name ``toml_path``."""
    return _build(raw, folder, toml_path)


def _sub(raw: dict, dotted: str):
    node = raw
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _build(raw: dict, folder: Path, toml_path: Path, require_recording: bool = True) -> Session:
    r = _Reader(toml_path)
    r.warn_unknown_keys(raw)
    for required in ("session", "rig"):
        if required not in raw:
            close = difflib.get_close_matches(required, [k for k in raw if k not in TOP_TABLES], n=1)
            hint = f" (found '[{close[0]}]': misspelt?)" if close else ""
            raise r.fail(required, f"missing required table [{required}]{hint}")
    s = r.table(raw["session"], "session", "session")
    rig = _build_rig(r, raw)
    antiswing = AntiSwing(**r.table(raw.get("antiswing", {}), "antiswing", "antiswing"))
    if antiswing.enabled and rig.pulleys is None:
        raise r.fail("rig.pulleys_m", "required when antiswing.enabled = true")
    platform = r.table(raw.get("platform", {}), "platform", "platform")
    alignment = Alignment(**r.table(raw.get("alignment", {}), "alignment", "alignment"))
    board = r.table(_sub(raw, "calibration.board") or {}, "calibration.board", "calibration.board")
    board = Board(**board)
    if board.type == "charuco" and board.marker_m is None:
        raise r.fail("calibration.board.marker_m", "required for a charuco board")
    cameras = _build_cameras(r, raw, folder, require_recording)
    markers = _build_markers(r, raw, rig, require_recording)
    stated = s["frame_interval_s"] if "frame_interval_s" in (raw.get("session") or {}) else None
    interval = frame_interval(stated, s["frame_interval_s"], [c.timestamps for c in cameras], toml_path)
    return Session(
        path=folder, toml_path=toml_path, name=s["name"] or folder.resolve().name, frame_interval_s=interval,
        notes=s["notes"], rig=rig, antiswing=antiswing,
        platform=Platform(log=_platform_log_path(platform["log"], folder), clock=platform["clock"]),
        alignment=alignment, board=board, cameras=cameras, markers=markers,
        simulation=_build_simulation(r, raw), fit=_build_fit(r, raw), raw=raw,
    )


def _build_rig(r: _Reader, raw: dict) -> Rig:
    rig = r.table(raw["rig"], "rig", "rig")
    if (rig["link_cable_m"] is None) != (rig["payload_mass_kg"] is None):
        missing = "rig.link_cable_m" if rig["link_cable_m"] is None else "rig.payload_mass_kg"
        raise r.fail(missing, "a double pendulum needs both link_cable_m and payload_mass_kg")
    damping = r.table(_sub(raw, "rig.damping") or {}, "rig.damping", "rig.damping")
    pulleys_raw = _sub(raw, "rig.pulleys_m")
    pulleys = None
    if pulleys_raw is not None:
        p = r.table(pulleys_raw, "rig.pulleys_m", "rig.pulleys_m")
        pulleys = Pulleys(C=p["C"], J=p["J"], Q=p["Q"])
    return Rig(
        hook_mass_kg=rig["hook_mass_kg"], main_cable_m=rig["main_cable_m"],
        suspension_point_m=rig["suspension_point_m"], payload_mass_kg=rig["payload_mass_kg"],
        link_cable_m=rig["link_cable_m"], gravity_m_s2=rig["gravity_m_s2"],
        damping=Damping(*(damping[f"{a}_n_m_s"] for a in ANGLES)), pulleys=pulleys,
    )


def _array_of_tables(r: _Reader, raw: dict, key: str) -> list:
    items = raw.get(key, [])
    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list):
        raise r.fail(key, f"must be an array of tables [[{key}]]")
    return items


def _build_cameras(r: _Reader, raw: dict, folder: Path, required: bool) -> tuple[Camera, ...]:
    items = _array_of_tables(r, raw, "camera")
    if not items and required:
        raise r.fail("camera", "at least one [[camera]] is required")
    cameras, names = [], set()
    for i, item in enumerate(items):
        c = r.table(item, "camera", f"camera[{i}]")
        if c["name"] in names:
            raise r.fail(f"camera[{i}].name", f"duplicate camera name '{c['name']}'")
        # the name is a file name: results/calibration/<camera>.json
        if not c["name"].strip() or c["name"] in (".", "..") or re.search(r"[/\\\x00]", c["name"]):
            raise r.fail(f"camera[{i}].name", f"camera name '{c['name']}' must be a plain file name (no '/', '\\', or '..')")
        names.add(c["name"])
        source = folder / c["source"]
        cameras.append(Camera(
            name=c["name"], source=source, timestamps=_timestamps_path(c["timestamps"], source, folder),
            exposure_s=c["exposure_s"], calibration=_calibration_path(c, folder),
            intrinsics_images=_opt_path(folder, c["intrinsics_images"]),
            extrinsics_image=_opt_path(folder, c["extrinsics_image"]),
            board_origin_m=c["board_origin_m"], board_x_axis=c["board_x_axis"], board_y_axis=c["board_y_axis"],
        ))
        if cameras[-1].calibration is None and c["intrinsics_images"] is None:
            raise r.fail(f"camera[{i}].calibration", f"camera '{c['name']}' needs a calibration file or intrinsics_images")
    return tuple(cameras)


def _platform_log_path(value: str | None, folder: Path) -> Path | None:
    """[platform].log, or SESSION/platform.csv when the key is absent and that file exists."""
    if value:
        return folder / value
    default = folder / "platform.csv"
    return default if default.exists() else None


def _calibration_path(camera: dict, folder: Path) -> Path | None:
    """[[camera]].calibration, or calib/<name>.json when neither it nor intrinsics_images is given."""
    if camera["calibration"]:
        return folder / camera["calibration"]
    default = folder / "calib" / f"{camera['name']}.json"
    return default if camera["intrinsics_images"] is None and default.exists() else None


def _opt_path(folder: Path, value: str | None) -> Path | None:
    return folder / value if value else None


def _timestamps_path(value: str | None, source: Path, folder: Path) -> Path | None:
    """The contract's default: timestamps.csv in a frame folder, <stem>_timestamps.csv beside a video.

    A folder is what is a directory on disk, whatever its name: "cam1.v2" has a suffix (sweep 5: its
    timestamps were ignored, the frames lost their 13 ms phase and psi1 went 0.02 -> 0.3 deg)."""
    if value:
        return folder / value
    folder_source = source.is_dir() or (source.suffix == "" and not source.exists())
    default = source / "timestamps.csv" if folder_source else source.with_name(f"{source.stem}_timestamps.csv")
    return default if default.exists() else None


def _build_markers(r: _Reader, raw: dict, rig: Rig, required: bool) -> tuple[Marker, ...]:
    markers, names = [], set()
    for i, item in enumerate(_array_of_tables(r, raw, "marker")):
        m = r.table(item, "marker", f"marker[{i}]")
        if m["name"] in names:
            raise r.fail(f"marker[{i}].name", f"duplicate marker name '{m['name']}'")
        names.add(m["name"])
        if m["appearance"] == "color" and m["bgr"] is None:
            raise r.fail(f"marker[{i}].bgr", "required for appearance = \"color\"")
        if m["role"] == "platform" and m["position_m"] is None:
            raise r.fail(f"marker[{i}].position_m", "required for a platform marker")
        markers.append(Marker(name=m["name"], role=m["role"], appearance=m["appearance"],
                              radius_m=m["radius_m"], bgr=m["bgr"], position_m=m["position_m"]))
    roles = [m.role for m in markers]
    if not required:
        return tuple(markers)
    if "hook" not in roles:
        raise r.fail("marker", "a [[marker]] with role = \"hook\" is required")
    if rig.is_double and "payload" not in roles:
        log.warning("%s: no [[marker]] with role = \"payload\": theta2/psi2 will not be measured", r.file)
    return tuple(markers)


def _build_simulation(r: _Reader, raw: dict) -> Simulation:
    sim = r.table(raw.get("simulation", {}), "simulation", "simulation")
    exc_raw = _sub(raw, "simulation.excitation")
    excitation = Excitation()
    if exc_raw is not None:
        e = r.table(exc_raw, "simulation.excitation", "simulation.excitation")
        base = (0.0, 0.0, 14.8, 6.0)
        if e["sea_state"] is not None:
            if e["sea_state"] not in SEA_STATES:
                raise r.fail("simulation.excitation.sea_state", f"must be 4, 5 or 6, got {e['sea_state']}")
            base = SEA_STATES[e["sea_state"]]
        names = ("roll_amplitude_deg", "pitch_amplitude_deg", "roll_period_s", "pitch_period_s")
        values = [e[n] if e[n] is not None else b for n, b in zip(names, base)]
        excitation = Excitation(*values, sea_state=e["sea_state"])
    return Simulation(initial_deg=np.asarray(sim["initial_deg"], float),
                      initial_rate_deg_s=np.asarray(sim["initial_rate_deg_s"], float),
                      duration_s=sim["duration_s"], excitation=excitation,
                      stated=tuple(k for k in ("initial_deg", "initial_rate_deg_s") if k in raw.get("simulation", {})))


def _build_fit(r: _Reader, raw: dict) -> Fit:
    f = r.table(raw.get("fit", {}), "fit", "fit")
    for group in f["free"]:
        if group not in FIT_FREE_GROUPS and not _is_parameter_name(group):
            close = difflib.get_close_matches(group, FIT_FREE_GROUPS, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise r.fail("fit.free", f"unknown parameter group '{group}'{hint}")
    return Fit(free=f["free"], window_s=f["window_s"])


def _is_parameter_name(name: str) -> bool:
    """A dotted session key that the fit can free one by one (e.g. 'rig.damping.theta1_n_m_s')."""
    return name.startswith(("rig.", "antiswing.", "simulation.", "time_offset", "fit.time_offset"))
