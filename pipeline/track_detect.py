"""Marker scores and blobs inside a region of interest of one frame.

Scores are in [0, 1] per pixel:

* ``color`` markers: the pixel's chroma (its BGR minus its grey level) projected on the
  marker's chroma direction, minus the chroma across that direction, both divided by the
  grey level and by the marker's own relative chroma. Dividing by the grey level makes
  the score invariant to shading (a shadowed marker keeps its hue and saturation); a
  dark floor in the divisor keeps noise in black regions from scoring. Grey cables,
  shadows and white highlights have no chroma and score 0.
* ``bright`` markers: (I - background) / (peak - background) in the ROI, the background
  being the ROI's median, so a blob is cut at half its height above the background.

A blob's centre is the score-weighted centroid of its pixels (sub-pixel). For a bright
sphere the weights follow the shading, which biases the centre toward the lit side when
the light is not at the camera. For colour markers the tracker replaces it by the
silhouette's centre (pipeline.track_centre): the colour score of a 4:2:0 video is at half
resolution and its edge moves with the background's brightness; see docs/tracking.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

DARK_FLOOR = 0.03  # of full scale, added to the grey level in the colour score's divisor
MIN_CONTRAST = 0.04  # of full scale: a bright blob must rise at least this far
THRESHOLD = 0.5  # score cut for a blob's core pixels
SATURATION = 0.6  # centroid weight = min(score / SATURATION, 1): the silhouette, soft at its edge


@dataclass(frozen=True)
class Blob:
    """One connected blob: centre (u, v) px in the full frame, shape and score."""

    u: float
    v: float
    area: float  # px
    elongation: float  # sqrt of the ratio of the second-moment eigenvalues (1 = round)
    score: float  # mean score over the blob, [0, 1]

    @property
    def radius(self) -> float:
        return float(np.sqrt(self.area / np.pi))


def full_scale(image: np.ndarray) -> float:
    """Full-scale value of the image's dtype (255 for uint8, 65535 for uint16, 1 for float)."""
    return float(np.iinfo(image.dtype).max) if image.dtype.kind in "ui" else 1.0


def color_reference(bgr) -> tuple[np.ndarray, float]:
    """Unit chroma direction (3,) of a BGR colour and its relative chroma |chroma| / grey."""
    ref = np.asarray(bgr, float)
    chroma = ref - ref.mean()
    norm = float(np.linalg.norm(chroma))
    if norm < 1e-6:
        raise ValueError(f"marker colour {tuple(bgr)} is grey: use appearance = \"bright\"")
    return (chroma / norm).astype(np.float32), norm / max(float(ref.mean()), 1.0)


def color_score(roi: np.ndarray, direction: np.ndarray, rel_chroma: float) -> np.ndarray:
    """Colour score (h, w) float32 of a BGR ROI (h, w, 3), any integer dtype."""
    return _color_score(roi, np.float32(1.0 / full_scale(roi)), direction.astype(np.float32),
                        np.float32(rel_chroma), np.float32(DARK_FLOOR))


@njit(nogil=True, cache=True)
def _color_score(roi, scale, direction, rel_chroma, dark_floor):  # pragma: no cover - compiled
    # One pass per pixel instead of numpy's seven temporaries: it was half the tracker's time.
    h, w = roi.shape[0], roi.shape[1]
    out = np.empty((h, w), np.float32)
    third = np.float32(1.0 / 3.0)
    for i in range(h):
        for j in range(w):
            b, g, r = roi[i, j, 0] * scale, roi[i, j, 1] * scale, roi[i, j, 2] * scale
            grey = (b + g + r) * third
            cb, cg, cr = b - grey, g - grey, r - grey
            along = cb * direction[0] + cg * direction[1] + cr * direction[2]
            across = np.sqrt(max(cb * cb + cg * cg + cr * cr - along * along, np.float32(0.0)))
            out[i, j] = min(max((along - across) / ((grey + dark_floor) * rel_chroma), np.float32(0.0)),
                            np.float32(1.0))
    return out


def bright_score(roi: np.ndarray) -> np.ndarray:
    """Bright-blob score (h, w) float32 of a grey (or BGR, converted) ROI."""
    if roi.ndim == 3:
        roi = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY)
    x = roi.astype(np.float32) * np.float32(1.0 / full_scale(roi))
    background = float(np.median(x))
    contrast = max(float(x.max()) - background, MIN_CONTRAST)
    return np.clip((x - background) / contrast, 0.0, 1.0)


def find_blobs(score: np.ndarray, offset: tuple[int, int] = (0, 0), min_area: float = 3.0) -> list[Blob]:
    """Blobs of ``score`` (h, w) above THRESHOLD, centres shifted by offset (x0, y0) px."""
    mask = (score > THRESHOLD).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    # The blob's edge pixels (partly covered, below the cut) join it, one pixel around its core.
    labels = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    weights = np.minimum(score * np.float32(1.0 / SATURATION), 1.0)
    blobs = []
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < min_area:
            continue
        x0, y0 = max(stats[k, cv2.CC_STAT_LEFT] - 1, 0), max(stats[k, cv2.CC_STAT_TOP] - 1, 0)
        x1 = stats[k, cv2.CC_STAT_LEFT] + stats[k, cv2.CC_STAT_WIDTH] + 1
        y1 = stats[k, cv2.CC_STAT_TOP] + stats[k, cv2.CC_STAT_HEIGHT] + 1
        sub = labels[y0:y1, x0:x1] == k
        blobs.append(_blob(weights[y0:y1, x0:x1] * sub, score[y0:y1, x0:x1] * sub, x0 + offset[0],
                           y0 + offset[1]))
    return blobs


def _blob(weights: np.ndarray, score: np.ndarray, x0: int, y0: int) -> Blob:
    """Weighted centroid and second moments of one blob; weights, score (h, w), 0 outside it."""
    ys, xs = np.nonzero(weights)
    w = weights[ys, xs].astype(float)
    total = w.sum()
    cx, cy = (w * xs).sum() / total, (w * ys).sum() / total
    dx, dy = xs - cx, ys - cy
    cov = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()], [(w * dx * dy).sum(), (w * dy * dy).sum()]])
    ev = np.linalg.eigvalsh(cov / total + np.eye(2) / 12.0)  # + pixel's own variance
    core = score[ys, xs] > THRESHOLD
    return Blob(u=x0 + cx, v=y0 + cy, area=float(total), elongation=float(np.sqrt(ev[1] / ev[0])),
                score=float(score[ys, xs][core].mean()))


def crop(image: np.ndarray, box: tuple[int, int, int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """The ROI of ``box`` (x0, y0, x1, y1), clipped to the image, and its offset (x0, y0)."""
    h, w = image.shape[:2]
    x0, y0 = max(0, box[0]), max(0, box[1])
    x1, y1 = min(w, box[2]), min(h, box[3])
    return image[y0:max(y0, y1), x0:max(x0, x1)], (x0, y0)
