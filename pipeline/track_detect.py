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

import math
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


def data_full_scale(image: np.ndarray) -> float:
    """Full scale of the data an image holds: 2^b - 1 for the fewest bits b (8, 10, 12, 14 or 16)
    that hold its largest value, for 16-bit frames; the dtype's full scale otherwise.

    A 10-, 12- or 14-bit sensor often writes its values unscaled into 16-bit frames (GenICam's
    unpacked Mono12 / BayerRG12 are LSB-aligned): measured against 65535 such a frame is 16
    times too dark, the colour score's dark floor swamps every marker and none is found.
    """
    if image.dtype != np.uint16:
        return full_scale(image)
    top = int(image.max())
    return float(next((2**b - 1 for b in (8, 10, 12, 14) if top < 2**b), 65535))


def color_reference(bgr) -> tuple[np.ndarray, float]:
    """Unit chroma direction (3,) of a BGR colour and its relative chroma |chroma| / grey."""
    ref = np.asarray(bgr, float)
    chroma = ref - ref.mean()
    norm = float(np.linalg.norm(chroma))
    if norm < 1e-6:
        raise ValueError(f"marker colour {tuple(bgr)} is grey: use appearance = \"bright\"")
    return (chroma / norm).astype(np.float32), norm / max(float(ref.mean()), 1.0)


def color_score(roi: np.ndarray, direction: np.ndarray, rel_chroma: float, scale: float | None = None) -> np.ndarray:
    """Colour score (h, w) float32 of a BGR ROI (h, w, 3), any integer dtype; scale: the data's full
    scale (:func:`data_full_scale`), default the dtype's."""
    return _color_score(roi, np.float32(1.0 / (scale or full_scale(roi))), direction.astype(np.float32),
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


def bright_score(roi: np.ndarray, scale: float | None = None) -> np.ndarray:
    """Bright-blob score (h, w) float32 of a grey (or BGR, converted) ROI; scale as in color_score."""
    if roi.ndim == 3:
        roi = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY)
    x = roi.astype(np.float32) * np.float32(1.0 / (scale or full_scale(roi)))
    background = float(np.median(x))
    contrast = max(float(x.max()) - background, MIN_CONTRAST)
    return np.clip((x - background) / contrast, 0.0, 1.0)


def find_blobs(score: np.ndarray, offset: tuple[int, int] = (0, 0), min_area: float = 3.0) -> list[Blob]:
    """Blobs of ``score`` (h, w) above THRESHOLD, centres shifted by offset (x0, y0) px.

    A blob is an 8-connected component of the pixels above THRESHOLD (its core, whose
    pixel count must reach min_area) grown by one pixel all round, so that its partly
    covered edge pixels join it; a pixel next to two cores joins the later one in raster
    order. Its centre is the centroid weighted by min(score / SATURATION, 1), its
    elongation from the weighted second moments plus each pixel's own variance (1/12),
    its score the mean score of its core. One nogil numba pass (:func:`_blob_moments`),
    so the cameras' trackers run in parallel.
    """
    if score.size == 0:
        return []
    stats = _blob_moments(np.ascontiguousarray(score, np.float32), np.float32(THRESHOLD),
                          np.float32(1.0 / SATURATION))
    return [Blob(u=offset[0] + cx, v=offset[1] + cy, area=total, elongation=elongation, score=mean_score)
            for core_px, total, cx, cy, elongation, mean_score in stats.tolist() if core_px >= min_area]


@njit(nogil=True, cache=True)
def _blob_moments(score, threshold, inv_saturation):  # pragma: no cover - compiled
    """Per blob, in raster order of its first core pixel: (core px, total weight, cx, cy, elongation,
    mean core score), an (n, 6) float64 array; see find_blobs."""
    h, w = score.shape
    labels, n, i0, i1, j0, j1 = _core_labels(score, threshold)
    sums = np.zeros((n + 1, 8))  # per label: w, w x, w y, w x x, w x y, w y y, core px, core score
    # only the cores' bounding box grown by one pixel can join a blob: on a search box the
    # noise leaves a positive score on about a quarter of the pixels, and visiting their
    # neighbourhoods there was most of this kernel's time
    for i in range(max(i0 - 1, 0), min(i1 + 2, h)):
        for j in range(max(j0 - 1, 0), min(j1 + 2, w)):
            s = score[i, j]
            if s <= 0.0:  # no weight: most of a search box
                continue
            k = 0  # the largest label within one pixel: the 3x3 dilation of the labels
            for a in range(max(i - 1, 0), min(i + 2, h)):
                for b in range(max(j - 1, 0), min(j + 2, w)):
                    k = max(k, labels[a, b])
            if k == 0:
                continue
            wt = min(s * inv_saturation, np.float32(1.0))
            acc = sums[k]
            acc[0] += wt
            acc[1] += wt * j
            acc[2] += wt * i
            acc[3] += wt * j * j
            acc[4] += wt * j * i
            acc[5] += wt * i * i
            if labels[i, j] > 0:
                acc[6] += 1.0
                acc[7] += s
    out = np.empty((n, 6))
    for k in range(1, n + 1):
        t, sx, sy, sxx, sxy, syy, core, core_sum = sums[k]
        cx, cy = sx / t, sy / t
        # central second moments per unit weight, + a pixel's own variance 1/12 on the diagonal
        vxx, vxy, vyy = sxx / t - cx * cx + 1.0 / 12.0, sxy / t - cx * cy, syy / t - cy * cy + 1.0 / 12.0
        half_gap = math.sqrt(0.25 * (vxx - vyy) ** 2 + vxy * vxy)
        mean = 0.5 * (vxx + vyy)
        out[k - 1] = (core, t, cx, cy, math.sqrt((mean + half_gap) / (mean - half_gap)), core_sum / core)
    return out


@njit(nogil=True, cache=True)
def _core_labels(score, threshold):  # pragma: no cover - compiled
    """(labels, n, i0, i1, j0, j1): labels (h, w) int32 of the n 8-connected components of
    score > threshold, 1..n in raster order of each component's first pixel, 0 elsewhere (two
    passes with union-find); rows i0..i1 and columns j0..j1 bound them (i0 > i1 when n = 0)."""
    h, w = score.shape
    labels = np.zeros((h, w), np.int32)
    parent = np.zeros(h * ((w + 1) // 2) + 2, np.int64)  # a new label needs an unset left neighbour
    count = 0
    for i in range(h):
        for j in range(w):
            if score[i, j] <= threshold:
                continue
            root = 0
            for a, b in ((i - 1, j - 1), (i - 1, j), (i - 1, j + 1), (i, j - 1)):  # the neighbours seen
                if 0 <= a and 0 <= b < w and labels[a, b] > 0:
                    other = _find(parent, labels[a, b])
                    if root == 0:
                        root = other
                    elif other != root:
                        root, other = min(root, other), max(root, other)
                        parent[other] = root
            if root == 0:
                count += 1
                parent[count] = count
                root = count
            labels[i, j] = root
    final = np.zeros(count + 1, np.int64)
    n, i0, i1, j0, j1 = 0, h, -1, w, -1
    for i in range(h):
        for j in range(w):
            if labels[i, j] > 0:
                root = _find(parent, labels[i, j])
                if final[root] == 0:
                    n += 1
                    final[root] = n
                labels[i, j] = final[root]
                i0, i1, j0, j1 = min(i0, i), max(i1, i), min(j0, j), max(j1, j)
    return labels, n, i0, i1, j0, j1


@njit(nogil=True, cache=True)
def _find(parent, k):  # pragma: no cover - compiled
    """The root of provisional label k, halving the path on the way."""
    while parent[k] != k:
        parent[k] = parent[parent[k]]
        k = parent[k]
    return k


def crop(image: np.ndarray, box: tuple[int, int, int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """The ROI of ``box`` (x0, y0, x1, y1), clipped to the image, and its offset (x0, y0)."""
    h, w = image.shape[:2]
    x0, y0 = max(0, box[0]), max(0, box[1])
    x1, y1 = min(w, box[2]), min(h, box[3])
    return image[y0:max(y0, y1), x0:max(x0, x1)], (x0, y0)
