"""Sub-pixel centre of a marker's image: a circle fitted to its silhouette's edge points.

The reconstruction models the centre of a sphere's image ellipse (pipeline.ukf_model.
sphere_image_centre), so the tracker must measure the silhouette, not where the light is.
A score-weighted centroid is pulled toward the lit side, by the background around the
rim (the colour score divides by the grey level: a brighter background on one side moves
that side's half-level inward) and, in colour video, by the chroma planes being stored
at half resolution (4:2:0): on the mp4v samples its error is 0.2 px median with a payload
bias of -0.09 px. Here (benchmarks/bench_centres.py compares the methods on the truth):

* the **edge signal** is the grey level, at full resolution; for colour markers the colour
  score is the **guide**: each ray's edge is searched within GUIDE_PX of where the score
  falls below 0.5 (so a background edge or the shading ramp inside is not taken);
* along RAYS rays from the rough centre the signal is sampled every STEP_PX px (bilinear);
  each ray's edge is its strongest change near the guide's edge (without a guide: the
  outermost change of at least STRONG_FRAC of the strongest), located where the profile
  crosses the mean of the level just inside (its extreme within EDGE_GAP_PX) and the
  level EDGE_GAP_PX outside: local levels, so shading and a background gradient move
  the edge points little and symmetrically;
* rays whose edge contrast is under MIN_CONTRAST_FRAC of the median (a cable, a
  neighbour, a background as bright as the rim) are dropped; a circle is fitted by
  least squares to the rest, refitted on its best TRIM fraction, then on the points
  within max(REJECT_K x the robust spread, REJECT_MIN_PX) of it: a cable across the
  marker or a highlight affects a few rays, not the circle.

Motion blur turns the disc into a short stadium; its edge is symmetric about the
mid-exposure centre, so the circle's centre stays there.
"""

from __future__ import annotations

import cv2
import numpy as np

RAYS = 48
STEP_PX = 0.25
EDGE_GAP_PX = 1.5  # levels are read this far inside and outside a ray's edge
MIN_EDGE_POINTS = 12  # fewer accepted edge points: no fit (the caller keeps its centroid)
GUIDE_PX = 1.25  # the colour score's edge is within this of the silhouette
RADIAL_PX = 1.5  # a colour blob's edge is within this of its area's radius
RADIUS_TOL_PX = 0.8  # a colour fit's radius farther than this from the blob's: refused (noisy edges)
STRONG_FRAC = 0.5  # of the ray's strongest edge: weaker ones are not the silhouette
MIN_CONTRAST_FRAC = 0.4  # of the median edge contrast
REJECT_K = 3.0
TRIM = 0.6
REJECT_MIN_PX = 0.35
PASSES = 2
CONVERGED_PX = 0.05
CONTRAST_RIM_PX = 0.5  # a small blob's grey centroid weighs pixels this far beyond its radius
CONTRAST_RING_PX = (2.5, 4.5)  # its background: a ring this far outside the radius
CONTRAST_PASSES = 2
MAX_SHIFT = 0.5  # of the radius: a fit farther from the rough centre is refused
_ANGLES = np.linspace(0.0, 2 * np.pi, RAYS, endpoint=False)
_DIRS = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=1).astype(np.float32)  # (RAYS, 2)


def edge_signal_bright(roi: np.ndarray) -> np.ndarray:
    """Grey level (h, w) float32 of a grey or BGR ROI."""
    if roi.ndim == 3:
        roi = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY)
    return roi.astype(np.float32)


def edge_points(signal: np.ndarray, centre: tuple[float, float], radius: float,
                guide: np.ndarray | None = None) -> np.ndarray:
    """Sub-pixel edge points (n, 2) (x, y in ROI pixels) of the blob around ``centre``.

    signal (h, w) float32: the grey level (either polarity); radius: rough image radius (px).
    guide (h, w) float32 in [0, 1] or None: the marker's score; when given, each ray's edge
    is the strongest change of ``signal`` within GUIDE_PX of where the guide falls below
    0.5, else the outermost strong change. Rays without a clear edge are left out.
    """
    s = np.arange(0.0, 1.4 * radius + 1.5 + 2 * EDGE_GAP_PX + 1.0, STEP_PX, dtype=np.float32)  # (S,)
    pts = np.asarray(centre, np.float32) + _DIRS[:, None, :] * s[None, :, None]  # (RAYS, S, 2)
    prof = cv2.remap(signal, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=np.nan)  # (RAYS, S)
    gap = int(round(EDGE_GAP_PX / STEP_PX))
    # the edge is searched from 0.6 r to 1.4 r + 1.5 px: not at the centre's noise, not at a cable beyond;
    # with a guide (a colour blob, whose area gives the silhouette's radius) within RADIAL_PX of r
    if guide is None:
        lo, hi = int(0.6 * radius / STEP_PX), int((1.4 * radius + 1.5) / STEP_PX)
    else:
        lo, hi = int(max(radius - RADIAL_PX, 1.0) / STEP_PX), int((radius + RADIAL_PX) / STEP_PX)
    if len(s) < lo + 2 * gap + 2:
        return np.empty((0, 2))
    grad = prof[:, 2:] - prof[:, :-2]  # (RAYS, S - 2), at s[1:-1]
    strength = np.abs(grad)
    if guide is not None:
        g = cv2.remap(guide, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=0.0)[:, 1:-1]  # (RAYS, S - 2)
        g_edge = np.argmax(g < 0.5, axis=1)[:, None]  # first sample out of the blob
        offset = np.arange(strength.shape[1])[None, :] - g_edge
        strength[np.abs(offset) > GUIDE_PX / STEP_PX] = 0.0
    strength[:, :max(lo, gap) - 1] = 0.0
    strength[:, min(hi, len(s) - gap - 2):] = 0.0
    strength = np.nan_to_num(strength, nan=0.0)
    # the silhouette is the outermost strong edge (inside it, shading makes weaker or opposite ones)
    peak = np.zeros_like(strength, dtype=bool)
    peak[:, 1:-1] = (strength[:, 1:-1] >= strength[:, :-2]) & (strength[:, 1:-1] >= strength[:, 2:])
    peak &= strength >= (1.0 if guide is not None else STRONG_FRAC) * strength.max(axis=1, keepdims=True)
    peak &= strength > 0
    has = peak.any(axis=1)
    k = strength.shape[1] - 1 - np.argmax(peak[:, ::-1], axis=1) + 1  # outermost peak, index into s
    k = np.where(has, k, len(s) // 2)
    rows = np.arange(RAYS)
    sign = np.sign(prof[rows, k - 1] - prof[rows, k + 1])  # +1: the marker is the brighter side here
    # inside: the extreme just within the edge (a shaded rim can be darker than the marker
    # 1.5 px in, and darker than the background); outside: the level EDGE_GAP_PX out
    window = prof[rows[:, None], k[:, None] + np.arange(-gap, 1)[None, :]]  # (RAYS, gap + 1)
    inner = np.where(sign > 0, np.fmax.reduce(window, axis=1), np.fmin.reduce(window, axis=1))
    outer = prof[rows, k + gap]
    level = 0.5 * (inner + outer)
    contrast = np.abs(inner - outer)
    valid = has & np.isfinite(contrast) & (contrast > 0)
    if valid.sum() < MIN_EDGE_POINTS:
        return np.empty((0, 2))
    # a ray whose edge is much weaker than the typical one meets a neighbour, a cable or noise
    valid &= contrast > MIN_CONTRAST_FRAC * np.median(contrast[valid])
    j = np.arange(2 * gap + 1)
    seg = sign[:, None] * (prof[rows[:, None], k[:, None] - gap + j[None, :]] - level[:, None])  # (RAYS, 2g+1)
    cross = (seg[:, :-1] >= 0) & (seg[:, 1:] < 0)  # (RAYS, 2g): the level is crossed after sample j
    near = np.argmin(np.where(cross, np.abs(j[None, :-1] - gap), np.iinfo(np.int32).max), axis=1)
    valid &= cross.any(axis=1)
    a, b = seg[rows, near], seg[rows, near + 1]
    dist = s[k - gap + near] + a / np.where(valid, a - b, 1.0) * STEP_PX
    return (pts[valid, 0] + _DIRS[valid] * dist[valid, None]).astype(float)


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares circle through points (n, 2), with outlier rejection.

    Returns centre (2,), radius and the mask (n,) of the points kept.
    """
    n = len(points)
    A = np.column_stack([points, np.ones(n)])  # (n, 3): x0 x + x1 y + x2 = x^2 + y^2 (Kasa)
    b = (points * points).sum(1)
    keep = np.ones(n, bool)
    centre, radius = np.full(2, np.nan), np.nan
    for it in range(5):
        if keep.sum() < 3:
            break
        Ak = A[keep]
        try:
            sol = np.linalg.solve(Ak.T @ Ak, Ak.T @ b[keep])  # normal equations (3 x 3)
        except np.linalg.LinAlgError:
            break
        centre = sol[:2] / 2
        radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
        resid = np.abs(np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) - radius)
        if it == 0:  # outliers pull the first fit: refit on its better TRIM fraction first
            new = resid <= np.partition(resid, int(TRIM * (n - 1)))[int(TRIM * (n - 1))]
        else:
            r_keep = resid[keep]
            median = np.partition(r_keep, len(r_keep) // 2)[len(r_keep) // 2]
            new = resid <= max(REJECT_K * 1.4826 * median, REJECT_MIN_PX)
        if (new == keep).all():
            break
        keep = new
    return centre, radius, keep


def silhouette_centre(signal: np.ndarray, centre: tuple[float, float], radius: float,
                      guide: np.ndarray | None = None, passes: int = PASSES) -> np.ndarray | None:
    """Centre (2,) (x, y, ROI pixels) of the circle fitted to the blob's edge, or None.

    signal (h, w) float32 (edge_signal_*), centre: rough centre in the ROI, radius: rough
    image radius (px). The edge search is repeated from the fitted circle (a bright
    marker's blob is only its lit part, so its rough centre and radius are off) up to
    ``passes`` times; one is enough from a colour blob's centroid. None when too few edge
    points survive or the fit is implausible.
    """
    start = np.asarray(centre, float)
    fit, r, best = start, radius, None
    for _ in range(passes):
        pts = edge_points(signal, tuple(fit), r, guide)
        if len(pts) < MIN_EDGE_POINTS:
            break
        new, new_r, keep = fit_circle(pts)
        low, high = (radius - RADIUS_TOL_PX, radius + RADIUS_TOL_PX) if guide is not None else (0.5 * radius,
                                                                                                2.0 * radius + 2)
        if (keep.sum() < MIN_EDGE_POINTS or not np.isfinite(new_r) or not low < new_r < high
                or np.hypot(*(new - start)) > MAX_SHIFT * radius + 1.0):
            break
        moved = float(np.hypot(*(new - fit)))
        fit, r, best = new, new_r, new
        if moved < CONVERGED_PX:
            break
    return best


def contrast_centroid(grey: np.ndarray, centre: tuple[float, float], radius: float,
                      min_contrast: float) -> np.ndarray | None:
    """Centre (2,) (x, y, ROI pixels) of a small blob from its full-resolution grey contrast, or None.

    grey (h, w) float32: the grey level; centre (x, y) and radius (px): the colour blob's.
    For a blob too small for an edge fit in chroma-subsampled video: its colour score comes
    from chroma planes stored at half resolution and, in motion-compensated video, displaced
    along the motion (a lead of 5-9 ms on the mp4v sea5 sample's pivot, docs/tracking.md),
    while the grey level is at full resolution. Weights are the grey level's departure from
    the background (the median of a ring CONTRAST_RING_PX outside the blob) in the blob's
    polarity, within radius + CONTRAST_RIM_PX of the centre, which is re-centred
    CONTRAST_PASSES times (the colour blob's centre may be off by the chroma's displacement).
    None when the blob is not at least ``min_contrast`` (grey levels) off its background.
    """
    h, w = grey.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    c = np.asarray(centre, float)
    for _ in range(CONTRAST_PASSES):
        d = np.hypot(xs - c[0], ys - c[1])
        ring = (d > radius + CONTRAST_RING_PX[0]) & (d <= radius + CONTRAST_RING_PX[1])
        if ring.sum() < 8:
            return None
        contrast = grey - np.float32(np.median(grey[ring]))
        core = d <= max(radius - 0.5, 0.75)
        inner = float(np.mean(contrast[core])) if core.any() else 0.0
        if abs(inner) < min_contrast:
            return None
        weights = np.clip(np.sign(inner) * contrast, 0.0, None) * (d <= radius + CONTRAST_RIM_PX)
        total = float(weights.sum())
        if not total > 0.0:
            return None
        c = np.array([(weights * xs).sum(), (weights * ys).sum()]) / total
    return c
