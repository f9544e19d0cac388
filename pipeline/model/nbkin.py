"""Numba twins of geometry.py and the platform-motion kinematics the kernel needs.

Vectors are 3-tuples of floats (stack values, no heap allocation inside the
right-hand side). tests/test_model_kinematics.py checks every twin against the numpy
functions of geometry.py, so the conventions cannot drift apart.

Motion encoding (built by motion.py): ``clock = [kind, offset_s, rate]`` with kind 0 =
still, 1 = sinusoid, 2 = piecewise-cubic log; the log (and the sinusoid) is evaluated at
``t_platform = offset_s + rate * t_camera``. ``msin = [roll_amp, roll_w, pitch_amp,
pitch_w]`` (rad, rad/s). ``breaks`` (k,) and ``coefs`` (6, 4, k-1) are a scipy PPoly of
the channels roll, pitch, yaw (rad), surge, sway, heave (m).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

KIND_STILL, KIND_SINE, KIND_LOG = 0, 1, 2
NJ = dict(cache=True, nogil=True, fastmath=False)


@njit(**NJ)
def vadd(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(**NJ)
def vsub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(**NJ)
def vscale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@njit(**NJ)
def vdot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(**NJ)
def vcross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(**NJ)
def rotx(a, v):
    """Rx(a) v (geometry.rot_x)."""
    c, s = math.cos(a), math.sin(a)
    return (v[0], c * v[1] - s * v[2], s * v[1] + c * v[2])


@njit(**NJ)
def roty(a, v):
    """Ry(a) v (geometry.rot_y)."""
    c, s = math.cos(a), math.sin(a)
    return (c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2])


@njit(**NJ)
def rotz(a, v):
    """Rz(a) v (geometry.rot_z)."""
    c, s = math.cos(a), math.sin(a)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


@njit(**NJ)
def swing_frame(theta, psi):
    """u(theta, psi) (geometry.swing_direction) and its partials u_theta, u_psi.

    Also the bias factors of d2u/dt2 = u_th thd'' + u_ps psd'' + h, with
    h = u_thth thd^2 + 2 u_thps thd psd + u_psps psd^2 and u_psps = -u:
    returns u, u_th, u_ps, u_thth, u_thps (each a 3-tuple).
    """
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    u = (cp * st, sp, -cp * ct)
    u_th = (cp * ct, 0.0, cp * st)
    u_ps = (-sp * st, cp, sp * ct)
    u_thth = (-cp * st, 0.0, cp * ct)
    u_thps = (-sp * ct, 0.0, -sp * st)
    return u, u_th, u_ps, u_thth, u_thps


@njit(**NJ)
def pose(t, clock, msin, breaks, coefs, out):
    """Platform pose at camera time t into out (3, 6): rows value, d/dt, d2/dt2 (camera clock).

    Channels roll, pitch, yaw (rad), surge, sway, heave (m). Outside a log's span the
    end pose is held (rates zero).
    """
    out[:, :] = 0.0
    kind = int(clock[0])
    if kind == KIND_SINE:  # on the time clock[1] + clock[2] t (the camera clock itself by default)
        rate = clock[2]
        tm = clock[1] + rate * t
        for ch in range(2):
            amp, w = msin[2 * ch], msin[2 * ch + 1]
            s, c = math.sin(w * tm), math.cos(w * tm)
            out[0, ch], out[1, ch], out[2, ch] = amp * s, amp * w * rate * c, -amp * (w * rate) ** 2 * s
    elif kind == KIND_LOG:
        rate = clock[2]
        tp = clock[1] + rate * t
        k = breaks.shape[0]
        held = tp <= breaks[0] or tp >= breaks[k - 1]
        i = min(max(np.searchsorted(breaks, tp) - 1, 0), k - 2)
        if held:
            tp = breaks[0] if tp <= breaks[0] else breaks[k - 1]
        x = tp - breaks[i]
        for ch in range(6):
            c0, c1, c2, c3 = coefs[ch, 0, i], coefs[ch, 1, i], coefs[ch, 2, i], coefs[ch, 3, i]
            out[0, ch] = ((c0 * x + c1) * x + c2) * x + c3
            if not held:
                out[1, ch] = rate * ((3.0 * c0 * x + 2.0 * c1) * x + c2)
                out[2, ch] = rate * rate * (6.0 * c0 * x + 2.0 * c1)


@njit(**NJ)
def ship_point(p_S, ps):
    """World position and the frame's rotated offset r = R p_S for one ship point.

    p_S: 3-tuple; ps: the (3, 6) pose array from pose(). Returns (p_W, r).
    """
    r = rotz(ps[0, 2], roty(ps[0, 1], rotx(ps[0, 0], p_S)))
    return (ps[0, 3] + r[0], ps[0, 4] + r[1], ps[0, 5] + r[2]), r


@njit(**NJ)
def ship_point_acc(r, ps):
    """World acceleration of a ship-fixed point with rotated offset r (3-tuple).

    R = Rz(yaw) Ry(pitch) Rx(roll): the angular velocity is
    w = rolld e1 + pitchd e2 + yawd e3 with e1 = Rz Ry x, e2 = Rz y, e3 = z, and
    a = T'' + alpha x r + w x (w x r).
    """
    pitch, yaw = ps[0, 1], ps[0, 2]
    rd, pd, yd = ps[1, 0], ps[1, 1], ps[1, 2]
    e1 = rotz(yaw, roty(pitch, (1.0, 0.0, 0.0)))
    e2 = rotz(yaw, (0.0, 1.0, 0.0))
    e3 = (0.0, 0.0, 1.0)
    w = vadd(vadd(vscale(rd, e1), vscale(pd, e2)), vscale(yd, e3))
    w2 = vadd(vscale(pd, e2), vscale(yd, e3))  # angular velocity of the frame Rz Ry, which carries e1
    alpha = vadd(vadd(vscale(ps[2, 0], e1), vscale(rd, vcross(w2, e1))),
                 vadd(vadd(vscale(ps[2, 1], e2), vscale(pd * yd, vcross(e3, e2))), vscale(ps[2, 2], e3)))
    a = vadd(vcross(alpha, r), vcross(w, vcross(w, r)))
    return (ps[2, 3] + a[0], ps[2, 4] + a[1], ps[2, 5] + a[2])


@njit(**NJ)
def ship_point_vel(r, ps):
    """World velocity of a ship-fixed point with rotated offset r: T' + w x r."""
    pitch, yaw = ps[0, 1], ps[0, 2]
    e1 = rotz(yaw, roty(pitch, (1.0, 0.0, 0.0)))
    e2 = rotz(yaw, (0.0, 1.0, 0.0))
    w = vadd(vadd(vscale(ps[1, 0], e1), vscale(ps[1, 1], e2)), (0.0, 0.0, ps[1, 2]))
    v = vcross(w, r)
    return (ps[1, 3] + v[0], ps[1, 4] + v[1], ps[1, 5] + v[2])
