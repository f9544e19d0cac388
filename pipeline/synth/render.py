"""Rendering of one camera frame: textured background, shaded spheres, thin cables,
motion blur over the exposure, optical blur, vignetting and sensor noise.

Images are built in float32 "radiance" in 8-bit digital numbers (DN, 0..255), BGR,
shape (H, W, 3), and only quantized at the end (:func:`expose`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.io import CameraCalibration
from pipeline.synth.camera import RayGrid, sphere_bbox, subpixel_grid


@dataclass(frozen=True)
class Imaging:
    """Imaging conditions (docs/synth.md lists each key, its unit and default)."""

    exposure_s: float = 0.004  # shutter open time; the frame time is mid-exposure
    substeps: int = 5  # sub-exposure renders averaged for motion blur
    supersample: int = 4  # n x n rays per pixel inside sphere boxes and on the board
    read_noise_dn: float = 1.5  # sensor read noise, std (DN)
    shot_noise_dn: float = 0.04  # shot noise variance per DN of signal (DN^2 / DN)
    psf_sigma_px: float = 0.6  # optical blur, Gaussian std (px)
    vignetting: float = 0.25  # relative brightness loss at the image corners
    ambient: float = 0.35  # unlit fraction of a marker's brightness (head-on light gives 1)
    texture_contrast: float = 0.25  # background texture amplitude relative to its mean
    background_dn: float = 110.0  # mean background brightness (DN)
    cable_width_px: int = 1
    cable_darkness: float = 0.7  # fraction of light a cable blocks where it covers a pixel


@dataclass(frozen=True)
class SphereSpec:
    """A marker sphere: radius (m) and colour (B, G, R) in DN."""

    name: str
    radius_m: float
    bgr: tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    """What is drawn: the marker spheres (order matches SubStates.centres)."""

    spheres: tuple[SphereSpec, ...]


@dataclass(frozen=True)
class SubStates:
    """World positions at the S sub-exposure times of one frame.

    centres: (S, M, 3) sphere centres; cables: (S, C, 2, 3) cable end points.
    """

    centres: np.ndarray
    cables: np.ndarray


@dataclass
class CameraView:
    """One camera's fixed rendering state: calibration, pixel rays, background, vignetting."""

    calibration: CameraCalibration
    rays: RayGrid
    background: np.ndarray  # (H, W, 3) float32 DN
    vignette: np.ndarray  # (H, W, 1) float32 gain
    gray: bool

    @classmethod
    def build(cls, calibration: CameraCalibration, imaging: Imaging, seed: int, gray: bool = False) -> "CameraView":
        w, h = calibration.image_size
        rng = np.random.default_rng(seed)
        return cls(calibration, RayGrid(calibration), textured_background(w, h, imaging, rng),
                   _vignette(calibration, imaging.vignetting), gray)


def textured_background(width: int, height: int, imaging: Imaging, rng: np.random.Generator) -> np.ndarray:
    """A lab-like background: multi-scale smooth texture, a few soft-edged panels, a
    vertical light gradient and a faint colour cast. Returns (H, W, 3) float32 DN."""
    tex = np.zeros((height, width), np.float32)
    for scale, weight in ((2.0, 0.25), (8.0, 0.35), (40.0, 0.4)):
        field = cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32), (0, 0), scale)
        tex += weight * field / max(float(field.std()), 1e-6)
    panels = np.zeros((height, width), np.float32)
    for _ in range(6):  # furniture, doors, cupboards: hard-ish edges a tracker must ignore
        x0, y0 = rng.integers(0, width), rng.integers(0, height)
        pw, ph = rng.integers(width // 10, width // 3), rng.integers(height // 10, height // 2)
        panels[y0:y0 + ph, x0:x0 + pw] += rng.uniform(-1.0, 1.0)
    panels = cv2.GaussianBlur(panels, (0, 0), 1.5)
    gradient = np.linspace(1.1, 0.85, height, dtype=np.float32)[:, None]
    grey = imaging.background_dn * gradient * (1 + imaging.texture_contrast * (0.6 * tex + 0.8 * panels))
    cast = rng.uniform(0.92, 1.08, 3).astype(np.float32)
    return np.clip(grey[..., None] * cast, 0, 255).astype(np.float32)


def _vignette(cal: CameraCalibration, strength: float) -> np.ndarray:
    """Radial brightness gain 1 at the principal point, 1 - strength at the farthest corner."""
    w, h = cal.image_size
    cx, cy = cal.K[0, 2], cal.K[1, 2]
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    r2 = (u - cx) ** 2 + (v - cy) ** 2
    return (1 - strength * r2 / r2.max()).astype(np.float32)[..., None]


def render_sphere(view: CameraView, centre_W: np.ndarray, radius: float, ambient: float, n: int):
    """Ray-trace one sphere inside its bounding box with n x n rays per pixel.

    Returns (box, coverage, light) or None: box = (u0, v0, u1, v1); coverage (h, w) is
    the fraction of rays hitting the sphere; light (h, w) the mean over all rays of
    hit * shading, shading = ambient + (1 - ambient) cos(incidence) for a light at the
    camera (a ring light), so the image is the true perspective image of a sphere.
    """
    box = sphere_bbox(view.calibration, centre_W, radius)
    if box is None:
        return None
    u0, v0, u1, v1 = box
    u, v = subpixel_grid(u0, v0, u1 - u0, v1 - v0, n)
    d = view.rays.directions(u, v)  # (h, w, n*n, 3)
    c = view.calibration.to_camera(centre_W)[0]
    b = d @ c
    disc = b * b - (c @ c - radius * radius)
    hit = disc > 0
    t = b - np.sqrt(np.where(hit, disc, 0.0))
    normal = (t[..., None] * d - c) / radius
    cos_inc = np.clip(-(normal * d).sum(-1), 0.0, 1.0)
    light = np.where(hit, ambient + (1 - ambient) * cos_inc, 0.0)
    return box, hit.mean(-1), light.mean(-1)


def _draw_cables(work: np.ndarray, origin: tuple[int, int], cal: CameraCalibration, cables: np.ndarray,
                 imaging: Imaging) -> None:
    """Darken ``work`` (h, w, 3) along the projected cables (C, 2, 3); origin = ROI top-left (u, v)."""
    if cables.shape[0] == 0:
        return
    s = np.linspace(0.0, 1.0, 32)[None, :, None]
    pts = cables[:, :1] * (1 - s) + cables[:, 1:] * s  # (C, 32, 3): straight in space, curved by distortion
    front = cal.to_camera(pts.reshape(-1, 3))[:, 2] > 0.05
    uv = cal.project(pts.reshape(-1, 3)).reshape(cables.shape[0], -1, 2) - np.asarray(origin, float)
    mask = np.zeros(work.shape[:2], np.uint8)
    shift = 4  # sub-pixel vertex positions (1/16 px)
    for line, ok in zip(uv, front.reshape(cables.shape[0], -1)):
        if ok.all():
            cv2.polylines(mask, [np.round(line * (1 << shift)).astype(np.int32)], False, 255,
                          imaging.cable_width_px, cv2.LINE_AA, shift)
    work *= 1 - imaging.cable_darkness * (mask.astype(np.float32) / 255.0)[..., None]


def _roi(view: CameraView, scene: Scene, states: SubStates) -> tuple[int, int, int, int] | None:
    """Union box (u0, v0, u1, v1) of everything that moves during the frame."""
    cal = view.calibration
    pts = [states.cables.reshape(-1, 3)] if states.cables.size else []
    pts.append(states.centres.reshape(-1, 3))
    pts = np.concatenate(pts)
    pts = pts[cal.to_camera(pts)[:, 2] > 0.05]
    if len(pts) == 0:
        return None
    uv = cal.project(pts)
    r = max(s.radius_m for s in scene.spheres) if scene.spheres else 0.0
    depth = max(float(cal.to_camera(pts)[:, 2].min()), r * 1.5)
    pad = int(np.ceil(cal.K[0, 0] * r / (depth - r) * 1.5)) + 4 if r else 4
    w, h = cal.image_size
    u0, v0 = np.floor(uv.min(0)).astype(int) - pad
    u1, v1 = np.ceil(uv.max(0)).astype(int) + pad
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    return (int(u0), int(v0), int(u1), int(v1)) if u1 > u0 and v1 > v0 else None


def _compose(view: CameraView, scene: Scene, centres: np.ndarray, cables: np.ndarray, roi, imaging: Imaging):
    """The ROI (h, w, 3) of one instant: background, cables, spheres painted far to near."""
    u0, v0, u1, v1 = roi
    work = view.background[v0:v1, u0:u1].copy()
    _draw_cables(work, (u0, v0), view.calibration, cables, imaging)
    depth = view.calibration.to_camera(centres)[:, 2]
    for i in np.argsort(-depth):
        sphere = scene.spheres[i]
        out = render_sphere(view, centres[i], sphere.radius_m, imaging.ambient, imaging.supersample)
        if out is None:
            continue
        (a0, b0, a1, b1), cover, light = out
        a0, b0, a1, b1 = max(a0, u0), max(b0, v0), min(a1, u1), min(b1, v1)
        if a1 <= a0 or b1 <= b0:
            continue
        bu, bv = a0 - out[0][0], b0 - out[0][1]
        cov = cover[bv:bv + b1 - b0, bu:bu + a1 - a0, None].astype(np.float32)
        lit = light[bv:bv + b1 - b0, bu:bu + a1 - a0, None].astype(np.float32)
        patch = work[b0 - v0:b1 - v0, a0 - u0:a1 - u0]
        patch[:] = patch * (1 - cov) + lit * np.asarray(sphere.bgr, np.float32)
    return work


def _draw_occluders(img: np.ndarray, view: CameraView, scene: Scene, centres: np.ndarray, occluded) -> None:
    """Cover each occluded sphere with a dark, soft-edged blob (a hand, a cable reel, ...)."""
    cal = view.calibration
    for i in occluded:
        c = centres[i]
        uv = cal.project(c[None])[0]
        depth = cal.to_camera(c[None])[0, 2]
        if depth <= 0:
            continue
        r_px = 2.5 * cal.K[0, 0] * scene.spheres[i].radius_m / depth
        mask = np.zeros(img.shape[:2], np.float32)
        cv2.ellipse(mask, (int(round(uv[0])), int(round(uv[1]))), (int(r_px * 1.3), int(r_px)), 30.0,
                    0.0, 360.0, 1.0, -1, cv2.LINE_AA)
        img *= 1 - 0.8 * mask[..., None]
        img += 0.8 * mask[..., None] * np.float32(45.0)


def expose(radiance: np.ndarray, view: CameraView, imaging: Imaging, rng: np.random.Generator) -> np.ndarray:
    """Optics and sensor: blur, vignetting, grey conversion, shot + read noise, 8-bit.

    radiance (H, W, 3) float32 DN -> (H, W, 3) or (H, W) uint8 (grey cameras).
    """
    img = radiance
    if imaging.psf_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), imaging.psf_sigma_px)
    img = img * view.vignette
    if view.gray:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    sigma = np.sqrt(np.float32(imaging.read_noise_dn ** 2) + np.float32(imaging.shot_noise_dn) * np.maximum(img, 0.0))
    # OpenCV's generator, seeded from ``rng``: 10-20x faster than numpy's for a whole frame
    cv2.setRNGSeed(int(rng.integers(2**31)))
    gauss = np.empty(img.shape, np.float32)
    cv2.randn(gauss, 0.0, 1.0)
    img = img + sigma * gauss
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_radiance(scene: Scene, view: CameraView, states: SubStates, imaging: Imaging, occluded=()) -> np.ndarray:
    """Noise-free image (H, W, 3) float32 DN: the average of the sub-exposure instants."""
    img = view.background.copy()
    roi = _roi(view, scene, states)
    if roi is not None:
        u0, v0, u1, v1 = roi
        acc = np.zeros((v1 - v0, u1 - u0, 3), np.float32)
        for centres, cables in zip(states.centres, states.cables):
            acc += _compose(view, scene, centres, cables, roi, imaging)
        img[v0:v1, u0:u1] = acc / len(states.centres)
    if len(occluded):
        _draw_occluders(img, view, scene, states.centres[len(states.centres) // 2], occluded)
    return img


def render_frame(scene: Scene, view: CameraView, states: SubStates, imaging: Imaging,
                 rng: np.random.Generator, occluded=()) -> np.ndarray:
    """One frame as the camera records it: (H, W, 3) BGR or (H, W) grey, uint8.

    states holds the moving parts at the sub-exposure times (S of them, spread over the
    exposure, centred on the frame time); occluded lists sphere indices to cover.
    """
    return expose(render_radiance(scene, view, states, imaging, occluded), view, imaging, rng)
