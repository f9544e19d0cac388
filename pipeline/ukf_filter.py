"""A vectorized unscented Kalman filter with innovation gating, its RTS smoother, and Q tuning.

filterpy's ``UnscentedKalmanFilter`` calls hx once per sigma point (~400 us a step); here
the same textbook steps use the weights of filterpy's ``MerweScaledSigmaPoints`` with an
hx that takes all sigma points at once (one ``cv2.projectPoints`` call per camera frame),
and the sigma points, filterpy's ``unscented_transform``, the cross covariance and the gain
in numba kernels (as numpy steps they cost ten small calls, 0.1 ms, per update; a test
checks the update against filterpy's ``UnscentedKalmanFilter.update``). The process model
is linear (constant velocity), so its unscented transform is exactly x = F x,
P = F P F' + Q, and the unscented RTS smoother reduces to the linear one: filterpy's
``rts_smoother`` with a per-step F and Q (one per time step dt).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, rts_smoother
from numba import njit
from scipy.optimize import minimize_scalar

from pipeline.ukf_model import StateLayout, process_noise, transition

log = logging.getLogger(__name__)

CORROBORATION_S = 0.5  # a gated marker is used, down-weighted, when another camera saw it pass the gate this recently


@dataclass(frozen=True)
class Group:
    """One camera frame's measurements: roles (k,) indices into ROLES, z (2k,) pixels."""

    index: int  # position in the list of all groups
    event: int  # index into FilterSetup.times
    cam: int
    frame: int
    roles: np.ndarray
    z: np.ndarray


@dataclass
class FilterSetup:
    """Everything a filter pass needs except the noise levels being tuned.

    times (E,) s, increasing; groups_at: E lists of Group; A_nom (E, 3) nominal suspension
    point per event; h(sigmas (S, n), A (3,), cam, roles) -> (S, 2k); sigma_px (n_cam,)
    pixel noise per camera; gate_chi2: per-marker (2 dof) Mahalanobis gate.
    """

    times: np.ndarray
    groups_at: list
    A_nom: np.ndarray
    h: Callable
    layout: StateLayout
    x0: np.ndarray
    P0: np.ndarray
    sigma_px: np.ndarray
    gate_chi2: float = 18.42  # chi-square 2 dof, P = 1e-4 of rejecting a good marker
    reinit: Callable | None = None  # Group -> (x, P): restart from that frame's pixels (ray casting)
    lost_after: int = 8  # consecutive camera frames in which a marker is gated = lost
    reinit_gap_s: float = 0.5  # no marker accepted for this long (a gap) restarts too
    wrong_branch: Callable | None = None  # (Group, x) -> True when x is on the mirror branch of that frame's rays
    start_event: int = 0  # the event of the frame x0 comes from; the filter starts there (see run_filter)

    def __post_init__(self):
        n = self.layout.n
        # alpha = 1, kappa = 0: sigma points at sqrt(n) sigma, no negative mean weight; the
        # weights Wm, Wc are filterpy's, the points themselves come from _sigma_points
        self.points = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)


@dataclass
class FilterRun:
    """A filter pass: posteriors x (E, n), P (E, n, n); transitions Fs, Qs (E, n, n), Fs[e]: e -> e+1.

    accepted: Group.index -> a bool (k,) mask of the markers that passed the gate; the
    likelihood terms (truncated NIS sum, log det S sum, dof) are over events >= burn_in.
    """

    x: np.ndarray
    P: np.ndarray
    Fs: np.ndarray
    Qs: np.ndarray
    accepted: dict
    nis: float = 0.0
    logdet: float = 0.0
    dof: int = 0
    n_gated: int = 0
    n_used: int = 0
    n_reinit: int = 0
    last_accepted: dict = field(default_factory=dict)  # (camera, role) -> time (s) it last passed the gate

    def neg2_profile_loglik(self) -> float:
        """-2 log L with R, Q scaled by the ML factor c = NIS / dof (concentrated likelihood)."""
        return self.logdet + self.dof * np.log(self.nis / self.dof) + self.dof


def run_filter(setup: FilterSetup, q_angle: float, q_pivot: float, stop: int | None = None,
               burn_in: int = 0) -> FilterRun:
    """Forward pass over events [0, stop): predict with the real dt, then update per camera frame.

    The pass starts at setup.start_event, the frame x0 was cast from: events before it (no
    hook seen yet, or outside the platform log) hold x0 with F = I, Q = 0, so the smoother
    carries the first informed state back to them. Predicting x0 forward from the record's
    first time instead spread the sigma points over tens of degrees when the first hook came
    late (a log starting 0.4 s into the video: psi2 818 deg at the first covered frame).
    """
    E = len(setup.times) if stop is None else stop
    n = setup.layout.n
    run = FilterRun(np.zeros((E, n)), np.zeros((E, n, n)), np.zeros((E, n, n)), np.zeros((E, n, n)), {})
    x, P = setup.x0.copy(), setup.P0.copy()
    model = _transition_cache(setup.layout, q_angle, q_pivot)
    start = setup.start_event
    gated_in_a_row = {}  # role -> its camera frames gated since it last passed
    first, last_ok = setup.times[min(start, E - 1)], {}  # role -> when that marker was last accepted
    for e in range(E):
        if 0 < e <= start:
            run.Fs[e - 1], run.Qs[e - 1] = np.eye(n), np.zeros((n, n))
        elif e > start:
            F, Q = run.Fs[e - 1], run.Qs[e - 1] = model(setup.times[e] - setup.times[e - 1])
            x = F @ x  # x = F x
            P = F @ P @ F.T + Q  # P = F P F' + Q
        for g in setup.groups_at[e] if e >= start else ():
            # after a long gap the sigma points would spread over tens of degrees, where the
            # unscented transform no longer approximates the projection: restart from the pixels
            # (the smoother still bridges the gap from both sides). A time criterion, not a std
            # one: an angle a single camera barely sees keeps a wide std legitimately.
            # Per marker too, when it returns: a payload hidden for 1 s while the hook passed ran its angles
            # to 113 deg, its return was gated, and the frames after it stood 5 deg off (an outside check)
            any_ok = max(last_ok.values(), default=first)  # a marker never accepted yet: the last of any
            unseen = max((setup.times[e] - last_ok.get(int(r), any_ok) for r in g.roles), default=0.0)
            x, P = _restart_if(unseen > setup.reinit_gap_s, setup, g, x, P, run)
            x, P = _update(setup, x, P, g, run, e >= burn_in)
            accepted = run.accepted[g.index]
            last_ok.update({int(r): setup.times[e] for r, a in zip(g.roles, accepted) if a})
            gated_in_a_row.update({int(r): 0 if a else gated_in_a_row.get(int(r), 0) + 1
                                   for r, a in zip(g.roles, accepted)})
            # a marker gated in every camera for a while: the state is on a wrong branch (one camera
            # sees a marker and its mirror image alike) or lost: restart from the pixels. Per marker:
            # a hook still passing does not hold up a payload whose angles run away meanwhile.
            lost = 0 in g.roles and max(gated_in_a_row.values(), default=0) >= setup.lost_after
            x, P = _restart_if(lost, setup, g, x, P, run)
            gated_in_a_row = {} if lost else gated_in_a_row
            # one camera cannot tell a marker from its mirror image across the line of sight, where
            # the two branches meet the filter may cross over: restart on the lower branch
            x, P = _restart_if(setup.wrong_branch is not None and setup.wrong_branch(g, x), setup, g, x, P, run)
        run.x[e], run.P[e] = x, P
    run.Fs[E - 1], run.Qs[E - 1] = np.eye(n), np.zeros((n, n))
    return run


def _restart_if(condition: bool, setup: FilterSetup, g: Group, x, P, run: FilterRun):
    """(x, P) restarted from group g's pixels (setup.reinit) when ``condition``, else unchanged. A restart
    casts the hook's ray, so a camera frame without the hook leaves the state to the next that has it (an
    outside check's hook hidden from one camera for 0.6 s crashed the reconstruction on such a frame)."""
    if not condition or setup.reinit is None or 0 not in g.roles:
        return x, P
    run.n_reinit += 1
    return setup.reinit(g)


def _transition_cache(layout: StateLayout, q_angle: float, q_pivot: float):
    """dt -> (F, Q), computed once per distinct dt (a session has only a few)."""
    cache = {}

    def model(dt: float):
        key = round(dt, 9)
        if key not in cache:
            cache[key] = transition(layout, dt), process_noise(layout, dt, q_angle, q_pivot)
        return cache[key]

    return model


def _update(setup: FilterSetup, x, P, g: Group, run: FilterRun, score: bool):
    """Unscented update with one camera frame's markers; gated markers are dropped or down-weighted (below)."""
    pts = setup.points
    sigmas = _sigma_points(x, P, pts.alpha**2 * (pts.n + pts.kappa))  # (2n+1, n)
    Z = setup.h(sigmas, setup.A_nom[g.event], g.cam, g.roles)  # (2n+1, 2k)
    r_var = float(setup.sigma_px[g.cam]) ** 2  # R = r_var I
    S, Pxz, y, d2, logdet2 = _innovation(sigmas, np.ascontiguousarray(Z, float), pts.Wm, pts.Wc, r_var,
                                         np.asarray(g.z, float))
    ok = d2 <= setup.gate_chi2
    run.accepted[g.index] = ok
    n_ok = int(np.count_nonzero(ok))
    run.n_gated += len(ok) - n_ok
    run.n_used += n_ok
    if score:  # truncated likelihood: a gated marker counts as if exactly on the gate
        run.nis += float(np.minimum(d2, setup.gate_chi2).sum())
        run.logdet += float(logdet2.sum())
        run.dof += 2 * len(d2)
    # A gated marker that another camera saw pass the gate within CORROBORATION_S is used,
    # down-weighted (a Huber-type update: its pixel variance grows by d2 / gate): two cameras
    # whose calibrations disagree by more than the pixel noise, or a state drifted along one
    # camera's line of sight, would otherwise gate each other in turn and the estimate follow
    # whichever is left (lossless sweep sessions: psi1 0.14 deg in the first second against 0.02
    # triangulated; a 6-DOF platform: psi2 0.15 against 0.03). Waiting for 5 gatings in a row
    # first, as before, lost those frames. A wrong blob far off still barely pulls (at 50 sigma
    # its weight is 1/2500); with one camera nothing changes (on the real film2 video, re-using
    # its gated hook made the filter restart 37 times instead of 4).
    now = setup.times[g.event]
    use = ok if n_ok == len(ok) else ok | _seen_elsewhere(run, g, now)
    run.last_accepted.update({(g.cam, int(r)): now for r in g.roles[ok]})
    if not use.any():
        return x, P
    extra_var = r_var * (np.maximum(d2 / setup.gate_chi2, 1.0) - 1.0)  # (k,) per marker: R_eff = R + extra
    return _gain_update(x, P, S, Pxz, y, np.nonzero(use)[0], extra_var)


@njit(nogil=True, cache=True)
def _sigma_points(x, P, scale):  # pragma: no cover - compiled
    """MerweScaledSigmaPoints.sigma_points(x (n,), P (n, n)) with sqrt = Cholesky: (2n+1, n).

    scale = lambda + n = alpha^2 (n + kappa); L = chol(scale P); rows x, x + L[:, k], x - L[:, k].
    """
    n = x.shape[0]
    L = np.linalg.cholesky(scale * P)
    sigmas = np.empty((2 * n + 1, n))
    sigmas[0] = x
    for k in range(n):
        sigmas[1 + k] = x + L[:, k]
        sigmas[1 + n + k] = x - L[:, k]
    return sigmas


@njit(nogil=True, cache=True)
def _innovation(sigmas, Z, Wm, Wc, r_var, z):  # pragma: no cover - compiled
    """The unscented measurement step for sigmas (S, n) (row 0 the prior mean x) and Z = h(sigmas) (S, 2k).

    zp = sum Wm Z_i; S = sum Wc (Z_i - zp)(Z_i - zp)' + r_var I (filterpy's unscented_transform);
    Pxz = sum Wc (X_i - x)(Z_i - zp)'; y = z - zp. Returns S (2k, 2k), Pxz (n, 2k), y (2k,)
    and per marker, from its 2x2 block S_jj: d2 = y_j' S_jj^-1 y_j and log det S_jj, each (k,).
    """
    zp = Wm @ Z
    dZ = Z - zp
    wdZ = dZ * Wc.reshape(-1, 1)
    S = dZ.T @ wdZ
    for i in range(S.shape[0]):
        S[i, i] += r_var
    Pxz = (sigmas - sigmas[0]).T @ wdZ
    y = z - zp
    k = y.shape[0] // 2
    d2, logdet = np.empty(k), np.empty(k)
    for j in range(k):
        a, b, c = S[2 * j, 2 * j], S[2 * j, 2 * j + 1], S[2 * j + 1, 2 * j + 1]
        det = a * c - b * b
        u, v = y[2 * j], y[2 * j + 1]
        d2[j] = (c * u * u - 2.0 * b * u * v + a * v * v) / det
        logdet[j] = math.log(det)
    return S, Pxz, y, d2, logdet


@njit(nogil=True, cache=True)
def _gain_update(x, P, S, Pxz, y, used, extra_var):  # pragma: no cover - compiled
    """Kalman update of x (n,), P (n, n) with the markers ``used`` (m,) (indices into the k).

    On the used markers' rows: S_eff = S + diag(extra_var) (the down-weighted ones);
    K = Pxz S_eff^-1; x = x + K y; P = P - K S_eff K', symmetrized.
    """
    m = used.shape[0]
    rows = np.empty(2 * m, np.int64)
    for i in range(m):
        rows[2 * i], rows[2 * i + 1] = 2 * used[i], 2 * used[i] + 1
    S_eff = np.empty((2 * m, 2 * m))
    for i in range(2 * m):
        for j in range(2 * m):
            S_eff[i, j] = S[rows[i], rows[j]]
        S_eff[i, i] += extra_var[rows[i] // 2]
    Pxz_u = np.ascontiguousarray(Pxz[:, rows])
    K = np.linalg.solve(S_eff, Pxz_u.T).T  # K = Pxz S^-1 (S symmetric)
    x_new = x + K @ y[rows]
    P_new = P - K @ S_eff @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


def _seen_elsewhere(run: FilterRun, g: Group, now: float) -> np.ndarray:
    """(k,) bool: another camera's frame passed the gate with this role within CORROBORATION_S."""
    return np.array([any(c != g.cam and role == r and now - t <= CORROBORATION_S
                         for (c, role), t in run.last_accepted.items()) for r in g.roles.tolist()])


def smooth(run: FilterRun) -> tuple[np.ndarray, np.ndarray]:
    """RTS smoother (filterpy.kalman.rts_smoother), per-step F, Q: (E, n), (E, n, n).

    Backwards: Pp = F P_k F' + Q; C = P_k F' Pp^-1; x_k += C (x_{k+1} - F x_k);
    P_k += C (P_{k+1} - Pp) C'.
    """
    xs, Ps, _, _ = rts_smoother(run.x, run.P, run.Fs, run.Qs)
    return xs, Ps


def tune_noise(setup: FilterSetup, q_pivot: float, stop: int, burn_in: int,
               log10_q_range=(-2.0, 4.0)) -> tuple[float, float]:
    """ML noise levels from the innovations of the first ``stop`` events.

    Searches log10 q_angle (rad^2/s^3; q_pivot fixed) for the largest concentrated
    likelihood, in which R and Q share the ML factor c = NIS / dof. Returns (q_angle, c):
    the final pass uses q_angle c, q_pivot c and pixel variances sigma_px^2 c.
    """
    runs: dict[float, FilterRun] = {}  # the passes made, so the best one is not run again

    def objective(log10_q):
        runs[log10_q] = run_filter(setup, 10.0**log10_q, q_pivot, stop, burn_in)
        return runs[log10_q].neg2_profile_loglik()

    res = minimize_scalar(objective, bounds=log10_q_range, method="bounded", options={"xatol": 0.3})
    best = runs[res.x] if res.x in runs else run_filter(setup, 10.0**res.x, q_pivot, stop, burn_in)
    c = best.nis / best.dof
    log.info("tuned q_angle = %.3g rad^2/s^3, pixel-variance factor %.3g (%d passes over %d events)",
             10.0**res.x * c, c, len(runs) + (res.x not in runs), stop)
    return 10.0**res.x, c
