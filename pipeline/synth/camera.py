"""Synthetic cameras: a pose from position + look-at, and each pixel's viewing ray.

Projection of points is always :meth:`calibration.io.CameraCalibration.project`
(OpenCV's projectPoints). Ray casting needs the inverse, the undistorted normalized
coordinates of a pixel; these are computed once per camera with ``cv2.undistortPoints``
(iterated to convergence: its default 5 iterations leave errors at the image corners)
on the pixel grid and interpolated bilinearly for sub-pixel samples (the distortion is
smooth, so the interpolation error is far below 1e-3 px).
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.io import CameraCalibration

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def look_at_calibration(name: str, image_size, focal_px, principal_px, dist, position_m, look_at_m,
                        up=(0.0, 0.0, 1.0)) -> CameraCalibration:
    """A world-fixed camera at ``position_m`` (3,) looking at ``look_at_m`` (3,), image x to the right.

    image_size: (width, height) px; focal_px: (fx, fy); principal_px: (cx, cy); dist: (5,).
    """
    c = np.asarray(position_m, float)
    z = np.asarray(look_at_m, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera looks along its up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image v grows downwards
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    K = np.array([[focal_px[0], 0.0, principal_px[0]], [0.0, focal_px[1], principal_px[1]], [0.0, 0.0, 1.0]])
    return CameraCalibration(camera=name, image_size=(int(image_size[0]), int(image_size[1])), K=K,
                             dist=np.asarray(dist, float), rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ c, rms_px=0.0)


class RayGrid:
    """Undistorted normalized image coordinates of any pixel position of one camera.

    The map covers pixel centres u = -1..W, v = -1..H so that sub-pixel samples of the
    border pixels interpolate rather than extrapolate.
    """

    def __init__(self, cal: CameraCalibration):
        w, h = cal.image_size
        u, v = np.meshgrid(np.arange(-1.0, w + 1.0), np.arange(-1.0, h + 1.0))
        pts = np.stack([u, v], -1).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(pts, np.asarray(cal.K, float), np.asarray(cal.dist, float),
                                 R=np.eye(3), P=np.eye(3), criteria=_UNDISTORT_CRITERIA)
        self.map = xy.reshape(h + 2, w + 2, 2)  # (H+2, W+2, 2)

    def normalized(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pixel positions u, v (...) -> undistorted normalized (x, y), shape (..., 2)."""
        gu = np.clip(u + 1.0, 0.0, self.map.shape[1] - 1.000001)
        gv = np.clip(v + 1.0, 0.0, self.map.shape[0] - 1.000001)
        iu, iv = gu.astype(np.intp), gv.astype(np.intp)
        fu, fv = (gu - iu)[..., None], (gv - iv)[..., None]
        m = self.map
        top = m[iv, iu] * (1 - fu) + m[iv, iu + 1] * fu
        bottom = m[iv + 1, iu] * (1 - fu) + m[iv + 1, iu + 1] * fu
        return top * (1 - fv) + bottom * fv

    def directions(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit viewing rays in the camera frame for pixel positions u, v (...): (..., 3)."""
        xy = self.normalized(u, v)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def subpixel_grid(u0: int, v0: int, width: int, height: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions of an n x n supersampling of pixels [u0, u0+width) x [v0, v0+height).

    Returns u, v each (height, width, n*n); pixel centres are integers (OpenCV convention).
    """
    offsets = (np.arange(n) + 0.5) / n - 0.5
    ou, ov = np.meshgrid(offsets, offsets)
    u = np.arange(u0, u0 + width, dtype=float)[None, :, None] + ou.ravel()[None, None, :]
    v = np.arange(v0, v0 + height, dtype=float)[:, None, None] + ov.ravel()[None, None, :]
    return np.broadcast_to(u, (height, width, n * n)), np.broadcast_to(v, (height, width, n * n))


def sphere_bbox(cal: CameraCalibration, centre_W: np.ndarray, radius: float, pad_px: int = 2):
    """Pixel box (u0, v0, u1, v1), end-exclusive and clipped to the image, that holds the
    sphere's image; None when the sphere is behind the camera or outside the image.

    The box comes from projecting the sphere's silhouette circle (its tangent points
    seen from the camera centre), enlarged by 10 %, so distortion is accounted for.
    """
    c = cal.to_camera(centre_W)[0]
    dist = np.linalg.norm(c)
    if c[2] <= radius or dist <= radius * 1.01:
        return None
    axis = c / dist
    a = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    ring_r = 1.1 * radius * np.sqrt(1 - (radius / dist) ** 2)
    phi = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring_c = c * (1 - (radius / dist) ** 2) + ring_r * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    ring_W = (ring_c - np.asarray(cal.tvec, float)) @ cal.R  # camera -> world
    uv = cal.project(ring_W)
    w, h = cal.image_size
    u0, v0 = np.floor(uv.min(0)).astype(int) - pad_px
    u1, v1 = np.ceil(uv.max(0)).astype(int) + pad_px + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    if u1 <= u0 or v1 <= v0:
        return None
    return int(u0), int(v0), int(u1), int(v1)
