"""The tracker's slow pixel errors, measured where the cameras disagree: a share of the angles' std.

The filter's std covers the tracker's white noise. A marker's tracked centre also errs
slowly: its shading, a cable at its rim, the background behind it, a codec's smearing move
it by a few hundredths of a pixel for seconds at a time (synthetic renders: per-track means
of 0.02-0.06 px, lag-1 correlations of 0.2-0.7; docs/reconstruction.md). The smoother cannot
average such errors away. With exact calibrations they left the std 25-45 % short of the
error on two free-swing ensembles (within 2 std: 73-91 %).

Part of a slow error moves the angles (the rig can be posed to fit it); the rest leaves the
cameras disagreeing, which the smoothed residuals show. Model: every track axis (camera x
marker x u/v) errs by its own slow b ~ N(0, sigma_b^2). Per grid frame, with the stacked
gains G (p, m) and sensitivities H (m, p) of reconstruct_std.camera_gains (p: angles, pivot offset) and P = I - H G
(the part of a pixel shift no pose of the rig absorbs), the residuals averaged over WINDOW_S
have E |rbar|^2 = sigma_b^2 tr(P'P) + tr(P C P') + w, where C is the calibration's pixel
covariance (its disagreement is the calibration term's, not the tracker's) and w the window
means' share of the white noise. sigma_b^2 is pooled over the record; the angles' share is
then sigma_b^2 G G'. One camera leaves no disagreement to measure (tr(P'P) ~ 0): sigma_b is then
SLOW_ERROR_PRIOR_PX.

Where the calibrations are exact (C = 0: a calibration file stating no uncertainty, as a
synthetic or externally surveyed one does) the whole sigma_b is the tracker's. With estimated
calibrations the disagreement is mostly theirs and not isotropic: on a 320 x 240 round trip the
cameras disagreed 3x more than the calibrations' covariance predicts while the angles' errors
were half their calibration std, and spreading all of that over the angles made the std 2.5-8.5x
the error. There sigma_b counts as tracking up to SLOW_ERROR_PRIOR_PX, the size the tracker's
slow errors had where they could be measured; the rest is the calibrations' own excess.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from pipeline.ukf_model import MarkerProjector

WINDOW_S = 1.0  # residuals averaged over this: longer than the white noise's reach, shorter than a swing's drift
RESIDUAL_CUT = 5.0  # residuals beyond this many robust sigmas of their track (gated blobs) are left out
MIN_FILL = 0.3  # a window holding fewer of its expected rows gives no mean
MIN_DOF_PER_FRAME = 0.5  # mean tr(P'P) below this: the cameras cannot disagree (one camera)
# Where nothing disagrees (one camera) the slow errors' size is assumed: the rms of what the cameras'
# disagreement gave on the exact-calibration free-swing ensembles (12 sessions, 0.013-0.039 px:
# docs/reconstruction.md). A one-grey-camera session's own tracks are slower still (hook 0.04,
# payload 0.11 px rms against the truth); so this is a floor, not a bound.
SLOW_ERROR_PRIOR_PX = 0.025


def predicted_pixels(h: MarkerProjector, xs: np.ndarray, A_nom: np.ndarray, groups: list) -> np.ndarray:
    """(R, 2) px: the pixels of every group's markers at the smoothed states xs (E, n), in the
    groups' order (build_timeline makes each group of consecutive measurement rows)."""
    return np.concatenate([h(xs[g.event][None], A_nom[g.event], g.cam, g.roles)[0].reshape(-1, 2) for g in groups])


def slow_residuals(h: MarkerProjector, xs: np.ndarray, A_nom: np.ndarray, timeline, tracks: list[tuple[int, int]],
                   frame_interval_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Window means of each track's smoothed residuals at the grid times, and their white share.

    tracks: (camera, role) in the order the gains stack them. Returns rbar (N, 2T) px (u, v
    per track; NaN where the window holds too few rows) and w (N, 2T) px^2: the track's robust
    residual variance over the window's row count.
    """
    uv = np.concatenate([g.z.reshape(-1, 2) for g in timeline.groups])
    residual = uv - predicted_pixels(h, xs, A_nom, timeline.groups)
    cam = np.concatenate([np.full(len(g.roles), g.cam) for g in timeline.groups])
    role = np.concatenate([g.roles for g in timeline.groups])
    t = np.concatenate([np.full(len(g.roles), timeline.times[g.event]) for g in timeline.groups])
    grid = timeline.grid_t
    rbar, white = np.full((len(grid), 2 * len(tracks)), np.nan), np.full((len(grid), 2 * len(tracks)), np.nan)
    expected = WINDOW_S / frame_interval_s
    for j, (c, r) in enumerate(tracks):
        sel = (cam == c) & (role == r)
        for axis in (0, 1):
            e, ts = residual[sel, axis], t[sel]
            if len(e) < 3:
                continue
            mad = 1.4826 * np.median(np.abs(e - np.median(e)))
            keep = np.abs(e - np.median(e)) <= RESIDUAL_CUT * max(mad, 1e-9)
            e, ts = e[keep], ts[keep]
            lo = np.searchsorted(ts, grid - WINDOW_S / 2, "left")
            hi = np.searchsorted(ts, grid + WINDOW_S / 2, "right")
            n = hi - lo
            sums = np.concatenate([[0.0], np.cumsum(e)])
            ok = n >= max(3, MIN_FILL * expected)
            col = 2 * j + axis
            rbar[ok, col] = (sums[hi[ok]] - sums[lo[ok]]) / n[ok]
            white[ok, col] = mad**2 / n[ok]
    return rbar, white


def slow_error_sigmas(rbar: np.ndarray, white: np.ndarray, H: np.ndarray, G: np.ndarray, C: np.ndarray | None,
                      groups: np.ndarray) -> np.ndarray | None:
    """sigma_b (n_groups,) px per group of track columns (groups (m,) ints from 0), over the frames
    where every track has a window mean; None where the cameras cannot disagree (one camera) or
    no frame has every track. rbar, white (N, m) from :func:`slow_residuals`; H (N, m, p), G (N, p, m)
    stacked over the cameras in the same track order; C (N, m, m) the calibration's pixel
    covariance or None. Each group's slow errors their own size. The pivot's small sphere errs slower than the hook and payload
    (sweep 6: 0.02-0.05 px), and pooled with them it tripled their share (theta2's std 2.5x its
    error). Per column j, summed over the frames: E rbar_j^2 - w_j - (P C P')_jj = sum_g sigma_g^2
    sum_{k in g} P_jk^2, solved for sigma_g^2 >= 0 (one group: the pooled ratio of the sums)."""
    frames = np.isfinite(rbar).all(axis=1)
    if not frames.any():
        return None
    P = np.eye(H.shape[1])[None] - np.einsum("nma,nak->nmk", H[frames], G[frames])
    if np.einsum("nij,nij->n", P, P).mean() < MIN_DOF_PER_FRAME:
        return None
    excess = np.sum(rbar[frames] ** 2 - white[frames], axis=0)  # (m,)
    if C is not None:
        excess -= np.einsum("nij,njk,nik->i", P, C[frames], P)
    n_groups = int(groups.max()) + 1
    a = np.stack([np.einsum("njk,njk->j", P[:, :, groups == g], P[:, :, groups == g]) for g in range(n_groups)], axis=1)
    if n_groups == 1:
        return np.array([np.sqrt(max(excess.sum(), 0.0) / a.sum())])
    return np.sqrt(nnls(a, excess)[0])


def stacked(gains: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """H (N, m, a) and G (N, a, m) over the gains' cameras in order."""
    return (np.concatenate([Hc for _, _, Hc in gains], axis=1), np.concatenate([Gc for _, Gc, _ in gains], axis=2))


def slow_error_std(G: np.ndarray, sigma_b: float | np.ndarray) -> np.ndarray:
    """Per-frame std (N, p) rad from independent slow pixel errors of sigma_b px, one size or one per
    column (m,): sqrt(diag(G diag(sigma_b^2) G'))."""
    var = np.broadcast_to(np.square(sigma_b), (G.shape[2],))
    return np.sqrt(np.einsum("nam,m->na", G**2, var))
