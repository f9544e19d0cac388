"""What the rig's geometry says about each marker's image, and which blob is which marker.

Priors come from the session: the pivot at A, the hook L1 from A, the payload L2 from
the hook, platform markers at their ship-frame positions. Sampling the swing angles
(±SWING_DEG) and the platform's roll and pitch (±PLATFORM_DEG) and projecting through
the calibration gives, per marker, the image region it can be in at all, its expected
image radius (radius_m over depth), and, per cable, the longest image distance between
the markers at its ends. Look-alike markers (same appearance and colour) are told apart
by a joint assignment (Hungarian) on distance to each marker's prediction and size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from calibration.io import CameraCalibration
from pipeline.model.geometry import ship_to_world, swing_direction
from pipeline.session import Marker, Session
from pipeline.track_detect import Blob

SWING_DEG = 60.0
PLATFORM_DEG = 15.0
MAX_ELONGATION = 3.0  # cables and edges are longer than 3 widths; a sphere (or half of one) is not
AREA_RATIO = (0.15, 4.0)  # blob area / expected disc area accepted
_GRID = 7  # samples per angle


@dataclass(frozen=True)
class MarkerPrior:
    """One marker as one camera should see it."""

    marker: Marker
    expected_uv: np.ndarray  # (2,) px, rig hanging still on a level platform
    radius_px: float  # expected image radius
    region: tuple[int, int, int, int]  # x0, y0, x1, y1 px: wherever it can be

    @property
    def group(self) -> tuple:
        """Markers of one group look alike."""
        return (self.marker.appearance, self.marker.bgr)


def _world_samples(session: Session, marker: Marker) -> np.ndarray:
    """Possible world positions (N, 3) of a marker's centre."""
    tilt = np.radians(np.linspace(-PLATFORM_DEG, PLATFORM_DEG, 3))
    roll, pitch = (a.ravel() for a in np.meshgrid(tilt, tilt))
    rig = session.rig
    if marker.role == "platform":
        return ship_to_world(marker.position_m, roll, pitch)
    A = ship_to_world(rig.suspension_point_m, roll, pitch)  # (9, 3)
    if marker.role == "pivot":
        return A
    swing = np.radians(np.linspace(-SWING_DEG, SWING_DEG, _GRID))
    th, ps = (a.ravel() for a in np.meshgrid(swing, swing))
    u = swing_direction(th, ps)  # (G, 3)
    M = (A[:, None, :] + rig.main_cable_m * u[None]).reshape(-1, 3)
    if marker.role == "hook":
        return M
    K = M[:, None, :] + (rig.link_cable_m or 0.0) * u[None]
    return K.reshape(-1, 3)


def _still_position(session: Session, marker: Marker) -> np.ndarray:
    rig = session.rig
    A = np.asarray(rig.suspension_point_m, float)
    down = np.array([0.0, 0.0, -1.0])
    return {
        "pivot": A, "hook": A + rig.main_cable_m * down,
        "payload": A + (rig.main_cable_m + (rig.link_cable_m or 0.0)) * down,
    }.get(marker.role, marker.position_m)


def marker_priors(session: Session, cal: CameraCalibration) -> dict[str, MarkerPrior]:
    """Per marker name, its prior in this camera."""
    w, h = cal.image_size
    priors = {}
    for marker in session.markers:
        still = _still_position(session, marker)
        depth = float(cal.to_camera(still)[0, 2])
        samples = _world_samples(session, marker)
        in_front = cal.to_camera(samples)[:, 2] > 0.05
        region = (0, 0, w, h)
        radius = max(cal.K[0, 0] * marker.radius_m / depth, 1.5) if depth > 0.05 else 10.0
        if in_front.all():
            uv = cal.project(samples)
            pad = int(np.ceil(3 * radius + 10))
            region = (max(0, int(uv[:, 0].min()) - pad), max(0, int(uv[:, 1].min()) - pad),
                      min(w, int(uv[:, 0].max()) + pad + 1), min(h, int(uv[:, 1].max()) + pad + 1))
        priors[marker.name] = MarkerPrior(marker, cal.project(still)[0], float(radius), region)
    return priors


def cable_limits(session: Session, cal: CameraCalibration, priors: dict[str, MarkerPrior]) -> dict:
    """{(name_a, name_b): longest image distance (px)} for markers joined by a cable."""
    rig = session.rig
    by_role = {p.marker.role: p.marker for p in priors.values()}
    limits = {}
    for a, b, length in (("pivot", "hook", rig.main_cable_m), ("hook", "payload", rig.link_cable_m)):
        if a in by_role and b in by_role and length:
            centre = _world_samples(session, by_role[a])
            ends = centre + length * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1],
                                               [0, 0, 1]])[:, None, :]
            pts = np.concatenate([centre, ends.reshape(-1, 3)])
            if (cal.to_camera(pts)[:, 2] <= 0.05).any():
                continue
            uv = cal.project(pts)
            d = np.linalg.norm(uv[len(centre):].reshape(6, -1, 2) - uv[None, :len(centre)], axis=2).max()
            pad = priors[by_role[a].name].radius_px + priors[by_role[b].name].radius_px
            limits[(by_role[a].name, by_role[b].name)] = 1.2 * float(d) + pad
    return limits


def blob_problem(blob: Blob, prior: MarkerPrior) -> str | None:
    """Why a blob cannot be this marker (a cable, the wrong size), or None."""
    if blob.elongation > MAX_ELONGATION:
        return f"elongated ({blob.elongation:.1f}:1, a cable or an edge)"
    ratio = blob.area / (np.pi * prior.radius_px ** 2)
    if ratio < AREA_RATIO[0]:
        return f"too small ({ratio:.2f} of the expected area)"
    if ratio > AREA_RATIO[1]:
        return f"too large ({ratio:.1f} x the expected area)"
    return None


def blob_quality(blob: Blob, prior: MarkerPrior) -> float:
    """Quality in [0, 1]: colour/brightness score x size agreement x roundness."""
    ratio = blob.area / (np.pi * prior.radius_px ** 2)
    return float(np.clip(blob.score * np.sqrt(min(ratio, 1.0 / ratio)) / blob.elongation, 0.0, 1.0))


def merge_blob(blobs: list[Blob], blob: Blob) -> None:
    """Add blob to blobs unless it is one already there, seen from another marker's search box.

    A box that cuts a blob moves its centroid by up to a radius, so "the same blob" is a
    centre within the larger radius of an earlier one (two markers overlapping that much are
    one blob in the image too); the larger (less cut) of the two is kept.
    """
    for i, old in enumerate(blobs):
        if np.hypot(blob.u - old.u, blob.v - old.v) < max(blob.radius, old.radius, 1.0):
            if blob.area > old.area:
                blobs[i] = blob
            return
    blobs.append(blob)


def assign(names: list[str], blobs: list[Blob], predictions: dict, search_px: dict,
           usable: dict | None = None) -> dict[str, int]:
    """Blob index per marker name, by least total cost; markers without a blob in reach are left out.

    predictions: name -> (2,) px; search_px: name -> reach (px); usable: name -> (B,) bool,
    the blobs that can be that marker (default: all). The cost is the squared distance to
    the prediction in units of the reach.
    """
    if not names or not blobs:
        return {}
    uv = np.array([[b.u, b.v] for b in blobs])
    cost = np.full((len(names), len(blobs)), 1e6)
    for i, name in enumerate(names):
        d = np.linalg.norm(uv - predictions[name], axis=1) / search_px[name]
        ok = (d <= 1.0) & (np.asarray(usable[name], bool) if usable else True)
        cost[i] = np.where(ok, d ** 2, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return {names[r]: int(c) for r, c in zip(rows, cols) if cost[r, c] < 1e6}


def cable_violations(positions: dict[str, np.ndarray], limits: dict) -> set[str]:
    """Names of markers too far (in the image) from a marker they hang on; the farther end is blamed."""
    bad = set()
    for (a, b), limit in limits.items():
        if a in positions and b in positions and np.linalg.norm(positions[a] - positions[b]) > limit:
            bad.add(b)
    return bad
