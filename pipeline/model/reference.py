"""An independent, plain implementation of the same physics, for cross-checks and as the
benchmark baseline: Cartesian Newton equations of the hook and payload with the two
cable tensions as unknowns (constraint forces), pure-Python right-hand side, scipy
solve_ivp with terminal events at the law's switches.

It shares with the fast simulator only the contract's definitions (geometry.py) and the
motion's roll/pitch formulas; A's acceleration is a central difference of
ship_to_world. It does not do Filippov sliding: it raises if the law chatters.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from pipeline.model.geometry import rig_points, ship_to_world, swing_angles, swing_direction_partials
from pipeline.model.motion import PlatformMotion
from pipeline.model.nbkin import KIND_LOG
from pipeline.model.params import ModelParams

_FD_H = 1e-4  # s, for A's acceleration by central differences


class _Rig:
    """Right-hand side of the 12-state Cartesian model x = (M, K, M', K') for one law mode."""

    def __init__(self, params: ModelParams, motion: PlatformMotion):
        if motion.kind == KIND_LOG:
            raise NotImplementedError("reference model: still or sinusoidal motion only")
        self.p, self.msin = params, motion.msin
        self.pulleys = [np.asarray(x, float) for x in (params.C_S, params.J_S, params.Q_S)] \
            if params.device_active else []

    def roll_pitch(self, t):
        amp_r, w_r, amp_p, w_p = self.msin
        return amp_r * np.sin(w_r * t), amp_p * np.sin(w_p * t)

    def ship(self, p_S, t):
        roll, pitch = self.roll_pitch(t)
        return ship_to_world(p_S, roll, pitch)

    def suspension(self, t):
        """A, A', A'' (3,) each, by central differences of the contract's ship_to_world."""
        a = self.ship(self.p.A_S, t + _FD_H * np.array([-1.0, 0.0, 1.0]))
        return a[1], (a[2] - a[0]) / (2 * _FD_H), (a[2] - 2 * a[1] + a[0]) / _FD_H**2

    @staticmethod
    def rates(d, v):
        """theta, psi and their rates of the cable vector d with velocity v (3,) each."""
        theta, psi = swing_angles(d)
        n = np.linalg.norm(d)
        psid = (v[1] * n**2 - d[1] * (d @ v)) / (n**3 * np.cos(psi))
        thetad = (-d[2] * v[0] + d[0] * v[2]) / (d[0] ** 2 + d[2] ** 2)
        return theta, psi, thetad, psid

    def tensions(self, psi_mode, th_mode, thetad, psid):
        p = self.p
        G = p.k_l * p.m1 * p.g
        extra = p.pretension_n if p.law == "symmetric" else 0.0
        t_q, t_j = (p.pretension_n, extra + G * psid) if psi_mode > 0 else (extra - G * psid, p.pretension_n)
        t_c = -G * thetad if th_mode == 1 else 0.0
        return [min(t, p.max_tension_n) for t in (t_c, t_j, t_q)]

    def damping_forces(self, d, theta, psi, thetad, psid, c_theta, c_psi, L):
        """Force f on the lower mass of a cable (and -f on the upper) whose generalized
        forces are -c theta' and -c psi' (u_theta, u_psi are orthogonal, |u_psi| = 1)."""
        u_t, u_p = swing_direction_partials(theta, psi)
        return -c_theta * thetad * u_t / (L * np.cos(psi) ** 2) - c_psi * psid * u_p / L

    def __call__(self, t, x, psi_mode, th_mode):
        p = self.p
        M, K, vM, vK = x[0:3], x[3:6], x[6:9], x[9:12]
        A, vA, aA = self.suspension(t)
        g = np.array([0.0, 0.0, -p.g])
        d1, d2 = M - A, K - M
        th1, ps1, th1d, ps1d = self.rates(d1, vM - vA)
        th2, ps2, th2d, ps2d = self.rates(d2, vK - vM)
        c = np.asarray(p.damping, float)
        fd1 = self.damping_forces(d1, th1, ps1, th1d, ps1d, c[0], c[1], p.L1)
        fd2 = self.damping_forces(d2, th2, ps2, th2d, ps2d, c[2], c[3], p.L2)
        F_aux = np.zeros(3)
        for pulley, T in zip(self.pulleys, self.tensions(psi_mode, th_mode, th1d, ps1d)):
            r = self.ship(pulley, t) - M
            F_aux += T * r / np.linalg.norm(r)
        e1, e2 = d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)
        # unknowns aM (3), aK (3), T1, T2: Newton for both masses + the two length constraints
        S = np.zeros((8, 8))
        b = np.zeros(8)
        S[0:3, 0:3] = p.m1 * np.eye(3)
        S[0:3, 6], S[0:3, 7] = e1, -e2
        b[0:3] = p.m1 * g + F_aux + fd1 - fd2
        S[3:6, 3:6] = p.m2 * np.eye(3)
        S[3:6, 7] = e2
        b[3:6] = p.m2 * g + fd2
        S[6, 0:3] = d1
        b[6] = d1 @ aA - (vM - vA) @ (vM - vA)
        S[7, 0:3], S[7, 3:6] = -d2, d2
        b[7] = -(vK - vM) @ (vK - vM)
        a = np.linalg.solve(S, b)
        return np.concatenate([vM, vK, a[0:3], a[3:6]])


def simulate_reference(params: ModelParams, motion: PlatformMotion, q0, qd0, t_out, rtol=1e-11, atol=1e-11,
                       method="DOP853", max_segments=100_000):
    """Angles q (N, 4) rad at t_out (N,) from the Cartesian model; double pendulum only."""
    if not params.is_double:
        raise NotImplementedError("reference model: double pendulum only")
    rig = _Rig(params, motion)
    t_out = np.asarray(t_out, float)
    A0, vA0, _ = rig.suspension(t_out[0])
    M, K = rig_points(A0, q0, params.L1, params.L2)
    u1t, u1p = swing_direction_partials(q0[0], q0[1])
    u2t, u2p = swing_direction_partials(q0[2], q0[3])
    vM = vA0 + params.L1 * (u1t * qd0[0] + u1p * qd0[1])
    vK = vM + params.L2 * (u2t * qd0[2] + u2p * qd0[3])
    x, t = np.concatenate([M, K, vM, vK]), t_out[0]
    psi_mode = 1 if qd0[1] >= 0 else -1
    th_mode = 1 if qd0[0] < 0 else 0
    out = np.full((t_out.size, 12), np.nan)
    tiny = 0  # consecutive zero-length segments: one is a start on the switch, more is chatter
    for _ in range(max_segments):
        events = _events(rig, psi_mode, th_mode) if params.device_active else None
        sol = solve_ivp(rig, (t, t_out[-1]), x, method=method, rtol=rtol, atol=atol, args=(psi_mode, th_mode),
                        events=events, dense_output=True)
        t_stop = sol.t[-1]
        sel = (t_out >= t) & (t_out <= t_stop)
        if sel.any():
            out[sel] = sol.sol(t_out[sel]).T
        if sol.status == 0:
            break
        which = 0 if sol.t_events[0].size else 1
        tiny = tiny + 1 if abs(t_stop - t) < 1e-9 else 0
        if tiny > 2:
            raise RuntimeError(f"reference model: the law chatters at t = {t:.6f} s (sliding not supported)")
        t, x = t_stop, sol.y_events[which][0]
        if which == 0:
            psi_mode = -psi_mode
        else:
            th_mode = 1 - th_mode
    A = np.array([rig.suspension(tk)[0] for tk in t_out])
    th1, ps1 = swing_angles(out[:, 0:3] - A)
    th2, ps2 = swing_angles(out[:, 3:6] - out[:, 0:3])
    return np.column_stack([th1, ps1, th2, ps2])


def _events(rig: _Rig, psi_mode: int, th_mode: int):
    """Terminal events: psi1' leaves the mode's sign region; theta1' leaves the C mode's region."""
    def rates(t, x):
        A, vA, _ = rig.suspension(t)
        return rig.rates(x[0:3] - A, x[6:9] - vA)

    def psi_event(t, x, *args):
        return rates(t, x)[3]

    def theta_event(t, x, *args):
        return rates(t, x)[2]

    psi_event.terminal, psi_event.direction = True, -1.0 if psi_mode > 0 else 1.0
    theta_event.terminal, theta_event.direction = True, 1.0 if th_mode == 1 else -1.0
    return [psi_event, theta_event]
