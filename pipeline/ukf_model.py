"""The reconstruction filter's model: state layout, process model, measurement function.

State x (n,) = [positions p, rates pdot], p = the swing angles (theta1, psi1[, theta2,
psi2], rad) followed, when the suspension point moves and no platform log says how, by
the offset dA (3, m) of A from its nominal world position. Every position coordinate
follows a constant-velocity model driven by white acceleration noise (docs/reconstruction.md
says why not the pendulum's own dynamics). The cable lengths are built into the
measurement function (M = A + L1 u(theta1, psi1), K = M + L2 u(theta2, psi2)), so they
hold exactly for every sigma point.

Measurement z (2k,) = the pixel positions (u0, v0, u1, v1, ...) of the k markers one
camera saw in one frame, predicted through the calibrated projection with distortion
(``CameraCalibration.project``) of the *apparent* centre of each marker sphere (see
:func:`sphere_image_centre`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from numba import njit

from calibration.io import CameraCalibration
from pipeline.model.geometry import rig_points, swing_angles, swing_direction
from pipeline.model.nbkin import NJ, swing_frame

ROLES = ("hook", "payload", "pivot")  # measurement roles, indexed 0, 1, 2 in groups


@dataclass(frozen=True)
class StateLayout:
    """Index bookkeeping of x = [p, p', p''...] (order blocks of n_pos each).

    n_angles: 2 (single pendulum) or 4; pivot: the offset dA (3,) of A is in p;
    order: derivatives kept per coordinate (2: constant velocity, 3: constant acceleration).
    """

    n_angles: int
    pivot: bool
    order: int = 3

    @property
    def n_pos(self) -> int:
        return self.n_angles + (3 if self.pivot else 0)

    @property
    def n(self) -> int:
        return self.order * self.n_pos

    @property
    def angles(self) -> slice:
        return slice(0, self.n_angles)

    @property
    def rates(self) -> slice:
        return slice(self.n_pos, self.n_pos + self.n_angles)

    @property
    def offset(self) -> slice:
        return slice(self.n_angles, self.n_pos)

    def block(self, derivative: int) -> slice:
        """Slice of all coordinates' ``derivative``-th time derivative."""
        return slice(derivative * self.n_pos, (derivative + 1) * self.n_pos)


def transition(layout: StateLayout, dt: float) -> np.ndarray:
    """Transition F (n, n) of the polynomial model: the (i, j) block is dt^(j-i) / (j-i)! I."""
    m, o = layout.n_pos, layout.order
    F = np.zeros((o, o))
    for i in range(o):
        for j in range(i, o):
            F[i, j] = dt ** (j - i) / math.factorial(j - i)
    return np.kron(F, np.eye(m))


def process_noise(layout: StateLayout, dt: float, q_angle: float, q_pivot: float) -> np.ndarray:
    """Discrete process noise Q (n, n) for white noise of spectral density q on the highest derivative.

    q_angle (rad^2/s^(2 order - 1)) on the angles, q_pivot (m^2/...) on dA. With o = order,
    Q_ij = q dt^(2o-1-i-j) / ((2o-1-i-j) (o-1-i)! (o-1-j)!) (the white noise integrated
    exactly over dt; o = 2 gives q [[dt^3/3, dt^2/2], [dt^2/2, dt]]).
    """
    m, o = layout.n_pos, layout.order
    Qc = np.zeros((o, o))
    for i in range(o):
        for j in range(o):
            p = 2 * o - 1 - i - j
            Qc[i, j] = dt**p / (p * math.factorial(o - 1 - i) * math.factorial(o - 1 - j))
    q = np.full(m, q_angle)
    q[layout.offset] = q_pivot
    return np.kron(Qc, np.diag(q))


def sphere_image_centre(R: np.ndarray, t: np.ndarray, centres_W: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """World points whose pinhole image is the centre of the sphere's image ellipse.

    R (3, 3), t (3,): world -> camera; centres_W (N, 3); radius (N,) m. Returns (N, 3).
    The tangent cone from the camera centre to a sphere at distance d has half-angle
    a = asin(r / d) about the centre ray, which makes an angle b with the optical axis.
    Its section by the image plane is an ellipse whose major axis lies along the radial
    line, from tan(b - a) to tan(b + a); its centre (the blob centroid a tracker measures)
    is their mean, displaced outward from tan(b) by about a^2 tan(b) / cos^2(b). That
    displacement (~0.05 px at 3.5 m, r 5 cm) is systematic, so it is modelled, not left
    as noise. Lens distortion is applied to this point afterwards (a second-order error).
    """
    Xc = centres_W @ R.T + t
    d = np.linalg.norm(Xc, axis=1)
    rho = np.hypot(Xc[:, 0], Xc[:, 1])
    a = np.arcsin(np.clip(radius / d, 0.0, 1.0))
    b = np.arctan2(rho, Xc[:, 2])
    rho_c = 0.5 * (np.tan(b + a) + np.tan(b - a))  # radial distance of the ellipse centre, z = 1
    scale = np.where(rho > 1e-12, rho_c * Xc[:, 2] / np.maximum(rho, 1e-12), 1.0)
    Xc_app = Xc * np.stack([scale, scale, np.ones_like(scale)], axis=1)
    return (Xc_app - t) @ R  # back to world: R^T (X_c - t)


class MarkerProjector:
    """h(x): sigma points -> predicted pixels of one camera's markers, one projectPoints call.

    calibrations: list indexed by camera index; lengths L1, L2 (None: single pendulum);
    radii (3,) sphere radius per role in ROLES (0: a point marker, no correction).
    """

    def __init__(self, calibrations: list[CameraCalibration], layout: StateLayout, L1: float,
                 L2: float | None, radii: np.ndarray, sphere_correction: bool = True):
        self.cals = calibrations
        self.poses = [(c.R, np.asarray(c.tvec, float)) for c in calibrations]
        self.lenses = [_lens(c) for c in calibrations]  # None: a lens model only OpenCV projects (tilted)
        self.layout, self.L1, self.L2 = layout, L1, L2
        self.radii = np.asarray(radii, float)
        self.sphere_correction = sphere_correction

    def points(self, sigmas: np.ndarray, A: np.ndarray) -> np.ndarray:
        """Sigma points (S, n), nominal A (3,) -> marker centres (S, 3 roles, 3) in W."""
        lay = self.layout
        A_s = A + sigmas[:, lay.offset] if lay.pivot else np.broadcast_to(A, (len(sigmas), 3))
        q = np.zeros((len(sigmas), 4))
        q[:, : lay.n_angles] = sigmas[:, lay.angles]
        M, K = rig_points(A_s, q, self.L1, self.L2)
        return np.stack([M, K, A_s], axis=1)

    def __call__(self, sigmas: np.ndarray, A: np.ndarray, cam: int, roles: np.ndarray) -> np.ndarray:
        """Sigma points (S, n) -> predicted z (S, 2k) for roles (k,) seen by camera ``cam``.

        The same points as ``points`` + :func:`sphere_image_centre`, in one numba pass (the
        numpy version was half of every filter update; a test checks they agree).
        """
        lay = self.layout
        # A (3,) or (S, 3) -> (S, 3) or (1, 3): a single A is not copied per sigma point
        A_s = A + sigmas[:, lay.offset] if lay.pivot else np.asarray(A, float).reshape(-1, 3)
        q = np.zeros((len(sigmas), 4))
        q[:, : lay.n_angles] = sigmas[:, lay.angles]
        R, t = self.poses[cam]
        args = (q, np.ascontiguousarray(A_s), self.L1, self.L2 or 0.0, np.asarray(roles, np.int64), self.radii, R, t,
                self.sphere_correction)
        if self.lenses[cam] is not None:
            return _marker_pixels(*args, *self.lenses[cam])
        return self.cals[cam].project(_apparent_marker_points(*args)).reshape(len(sigmas), 2 * len(roles))


@njit(**NJ)
def _apparent_marker_points(q, A, L1, L2, roles, radii, R, t, correct):  # pragma: no cover - compiled
    """q (S, 4), A (S, 3) or (1, 3) (one A for all) -> (S*k, 3) world points of roles (k,), sigma-major;
    L2 = 0: no payload."""
    S, k = q.shape[0], roles.shape[0]
    out = np.empty((S * k, 3))
    for s in range(S):
        a = s if A.shape[0] > 1 else 0
        u1 = swing_frame(q[s, 0], q[s, 1])[0]
        u2 = swing_frame(q[s, 2], q[s, 3])[0]
        for j in range(k):
            for c in range(3):
                M = A[a, c] + L1 * u1[c]
                out[s * k + j, c] = (M if roles[j] == 0 else (M + L2 * u2[c] if L2 > 0.0 else np.nan)
                                     if roles[j] == 1 else A[a, c])
            if correct:
                _apparent_centre(out[s * k + j], R, t, radii[roles[j]])
    return out


def _lens(cal: CameraCalibration) -> tuple[float, float, float, float, np.ndarray] | None:
    """(fx, fy, cx, cy, d (12,): k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4) for :func:`_marker_pixels`, or None
    for a tilted sensor model (14 numbers with a tilt), which only cv2.projectPoints applies."""
    dist = np.asarray(cal.dist, float).ravel()
    if dist.size > 12 and np.any(dist[12:]):
        return None
    d = np.zeros(12)
    d[:min(dist.size, 12)] = dist[:12]
    K = np.asarray(cal.K, float)
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), d


@njit(**NJ)
def _marker_pixels(q, A, L1, L2, roles, radii, R, t, correct, fx, fy, cx, cy, d):  # pragma: no cover - compiled
    """_apparent_marker_points projected as cv2.projectPoints does (pinhole, then OpenCV's radial
    (rational), tangential and thin-prism distortion): (S, 2k) pixels, in one pass.

    cv2.projectPoints was a third of every filter update, most of it in argument conversion.
    """
    P = _apparent_marker_points(q, A, L1, L2, roles, radii, R, t, correct)
    out = np.empty((q.shape[0], 2 * roles.shape[0]))
    flat = out.reshape(-1)
    for i in range(P.shape[0]):
        X = R[0, 0] * P[i, 0] + R[0, 1] * P[i, 1] + R[0, 2] * P[i, 2] + t[0]
        Y = R[1, 0] * P[i, 0] + R[1, 1] * P[i, 1] + R[1, 2] * P[i, 2] + t[1]
        Z = R[2, 0] * P[i, 0] + R[2, 1] * P[i, 1] + R[2, 2] * P[i, 2] + t[2]
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        r4, r6 = r2 * r2, r2 * r2 * r2
        radial = (1.0 + d[0] * r2 + d[1] * r4 + d[4] * r6) / (1.0 + d[5] * r2 + d[6] * r4 + d[7] * r6)
        xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x) + d[8] * r2 + d[9] * r4
        yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y + d[10] * r2 + d[11] * r4
        flat[2 * i], flat[2 * i + 1] = fx * xd + cx, fy * yd + cy
    return out


@njit(**NJ)
def _apparent_centre(P, R, t, radius):  # pragma: no cover - compiled
    """In place: the world point (3,) of sphere_image_centre for one sphere centre P.

    Written out in scalars: small-matrix products allocate inside numba (half its time).
    """
    x = R[0, 0] * P[0] + R[0, 1] * P[1] + R[0, 2] * P[2] + t[0]
    y = R[1, 0] * P[0] + R[1, 1] * P[1] + R[1, 2] * P[2] + t[1]
    z = R[2, 0] * P[0] + R[2, 1] * P[1] + R[2, 2] * P[2] + t[2]
    rho = math.hypot(x, y)
    a = math.asin(min(max(radius / math.sqrt(rho * rho + z * z), 0.0), 1.0))
    b = math.atan2(rho, z)
    scale = 0.5 * (math.tan(b + a) + math.tan(b - a)) * z / rho if rho > 1e-12 else 1.0
    x, y, z = x * scale - t[0], y * scale - t[1], z - t[2]
    for c in range(3):  # R^T (X - t)
        P[c] = R[0, c] * x + R[1, c] * y + R[2, c] * z


def pixel_rays(cal: CameraCalibration, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) -> world rays: camera centre (3,) and unit directions (N, 3)."""
    xn = cv2.undistortPoints(np.asarray(uv, float).reshape(-1, 1, 2), np.asarray(cal.K, float),
                             np.asarray(cal.dist, float)).reshape(-1, 2)
    d = np.column_stack([xn, np.ones(len(xn))]) @ cal.R  # R^T [x, y, 1] per row
    return cal.centre_W, d / np.linalg.norm(d, axis=1, keepdims=True)


def ray_sphere_roots(origin: np.ndarray, d: np.ndarray, centre: np.ndarray, radius: float):
    """Both intersections of rays origin + s d (d (N, 3) unit) with a sphere: (lower, upper), each (N, 3).

    A ray that misses takes its point closest to the sphere (pushed onto it), so a noisy
    pixel near the silhouette still gives a usable start; then lower == upper.
    """
    oc = origin - centre
    b = d @ oc
    root = np.sqrt(np.maximum(b**2 - (oc @ oc - radius**2), 0.0))
    pts = origin + np.stack([-b - root, -b + root], axis=1)[..., None] * d[:, None, :]  # (N, 2, 3)
    v = pts - centre
    pts = centre + radius * v / np.linalg.norm(v, axis=2, keepdims=True)
    lower = np.argmin(pts[..., 2], axis=1)
    rows = np.arange(len(d))
    return pts[rows, lower], pts[rows, 1 - lower]


def ray_sphere_below(origin: np.ndarray, d: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """The lower intersection (N, 3) of :func:`ray_sphere_roots`: a pendulum hangs below its pivot."""
    return ray_sphere_roots(origin, d, centre, radius)[0]


def initial_angles(cal: CameraCalibration, uv_hook: np.ndarray, uv_payload: np.ndarray | None,
                   A: np.ndarray, L1: float, L2: float | None,
                   upper: tuple[bool, bool] = (False, False)) -> tuple[np.ndarray, np.ndarray]:
    """Angles q (4,) rad from one camera's hook (2,) and payload (2,) pixels by ray casting, and
    their ambiguity (4,) rad: |q(lower) - q(upper)| where the upper intersection is a plausible
    swing too (all angles below PLAUSIBLE_RAD), else 0.

    The hook lies on the sphere of radius L1 about A, the payload on that of radius L2
    about the hook; the lower intersection is taken, or the upper one for the markers that
    ``upper`` (hook, payload) names, where it is plausible. A camera nearly level with a
    marker sees both intersections close together (the depth is then barely observable),
    which the ambiguity reports. A missing payload gives theta2 = psi2 = 0, ambiguity 0.
    """
    q, spread = np.zeros(4), np.zeros(4)
    origin, d = pixel_rays(cal, uv_hook)
    M, M_up = (p[0] for p in ray_sphere_roots(origin, d, A, L1))
    q[:2], spread[:2] = _branch_angles(M - A, M_up - A, upper[0])
    if uv_payload is not None and L2 is not None:
        M = A + L1 * swing_direction(*q[:2])
        origin, d = pixel_rays(cal, uv_payload)
        K, K_up = (p[0] for p in ray_sphere_roots(origin, d, M, L2))
        q[2:], spread[2:] = _branch_angles(K - M, K_up - M, upper[1])
    return q, spread


def on_upper_branch(cal: CameraCalibration, uv: np.ndarray, centre: np.ndarray, radius: float,
                    point: np.ndarray, min_separation_m: float) -> bool:
    """True when ``point`` (3,) is nearer the upper than the lower intersection of the pixel uv's (2,)
    ray with the sphere (centre (3,), radius), and those lie more than min_separation_m apart."""
    origin, d = pixel_rays(cal, uv)
    lower, upper = (p[0] for p in ray_sphere_roots(origin, d, centre, radius))
    if np.linalg.norm(upper - lower) <= min_separation_m:
        return False
    return bool(np.linalg.norm(point - upper) < np.linalg.norm(point - lower))


PLAUSIBLE_RAD = math.radians(45.0)  # an upper intersection swinging further than this is not a candidate


def _branch_angles(lower: np.ndarray, upper: np.ndarray, take_upper: bool) -> tuple[np.ndarray, np.ndarray]:
    """Swing angles (2,) of the lower branch (3,), or of a plausible upper one when take_upper,
    and their spread (2,) to the plausible other branch (0 when the upper one is not)."""
    q_low, q_up = np.array(swing_angles(lower)), np.array(swing_angles(upper))
    if np.max(np.abs(q_up)) > PLAUSIBLE_RAD:
        return q_low, np.zeros(2)
    return (q_up if take_upper else q_low), np.abs(q_low - q_up)
