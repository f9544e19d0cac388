"""Small synthetic scenes for the calibration and tracking tests (no renderer needed).

A camera looks along +y at the rig (image u = world x, v = -world z); markers are
shaded discs drawn 4x supersampled, so the true centre is the projection of the sphere
centre to well under 0.05 px. Everything is small (320 x 240) to keep tests quick.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calibration.io import CameraCalibration, save_calibration
from pipeline.model.geometry import rig_points

SIZE = (320, 240)
FOCAL = 300.0
A_W = np.array([0.0, 0.0, 2.0])
L1, L2 = 1.0, 0.5
CAMERA_W = np.array([0.0, -3.0, 1.1])
SS = 4  # supersampling


def side_camera(name: str = "cam0") -> CameraCalibration:
    """A distortion-free camera at CAMERA_W looking along +y."""
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    rvec = cv2.Rodrigues(R)[0].ravel()
    K = np.array([[FOCAL, 0, SIZE[0] / 2 - 0.5], [0, FOCAL, SIZE[1] / 2 - 0.5], [0, 0, 1]])
    return CameraCalibration(camera=name, image_size=SIZE, K=K, dist=np.zeros(5), rvec=rvec,
                             tvec=-R @ CAMERA_W, rms_px=0.1)


def swing(t: np.ndarray, period: float = 1.7, amp_deg: float = 20.0) -> np.ndarray:
    """q (N, 4) of a planar swing: theta1 = amp sin, theta2 = 1.3 amp sin (rad)."""
    th = np.radians(amp_deg) * np.sin(2 * np.pi * t / period)
    return np.stack([th, 0.3 * th, 1.3 * th, 0.2 * th], -1)


def truth_points(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World hook and payload centres, each (N, 3)."""
    return rig_points(A_W, swing(t), L1, L2)


def _ss(uv) -> tuple[int, int]:
    """Supersampled integer point of a pixel position."""
    return tuple(int(round((v + 0.5) * SS - 0.5)) for v in uv)


def render(cal: CameraCalibration, spheres, cables=(), stripes=(), rng=None, grey=False,
           dtype=np.uint8, ambient: float = 0.35) -> np.ndarray:
    """One frame: spheres [(centre_W (3,), radius_m, bgr)], cables [(p_W, q_W)] as dark lines,
    stripes [(uv0, uv1, bgr)] as coloured 2-px lines (cable-like distractors).

    Spheres are lit from the upper left: shade = ambient + (1 - ambient) * lambert, so a
    low ambient gives a strongly shaded sphere, ambient near 1 a retro-reflector or LED.
    """
    w, h = cal.image_size
    row = (np.arange(h * SS, dtype=np.float32) + 0.5) / SS - 0.5  # OpenCV pixel coordinates
    col = (np.arange(w * SS, dtype=np.float32) + 0.5) / SS - 0.5
    img = (110 + 30 * col[None, :, None] / w + 20 * row[:, None, None] / h).repeat(3, axis=2)
    img[: h * SS // 3, : w * SS // 3] *= 0.6  # a shadow over one corner
    for p, q in cables:
        a, b = cal.project(np.array([p, q]))
        cv2.line(img, _ss(a), _ss(b), (60, 60, 60), SS)
    for uv0, uv1, bgr in stripes:
        cv2.line(img, _ss(uv0), _ss(uv1), bgr, 2 * SS)
    for centre, radius, bgr in spheres:
        uv = cal.project(centre)[0]
        r_px = FOCAL * radius / cal.to_camera(centre)[0, 2]
        x0, x1 = (max(0, int((uv[0] + k * (r_px + 2)) * SS)) for k in (-1, 1))
        y0, y1 = (max(0, int((uv[1] + k * (r_px + 2)) * SS)) for k in (-1, 1))
        dx, dy = np.meshgrid((col[x0:x1] - uv[0]) / r_px, (row[y0:y1] - uv[1]) / r_px)
        inside = dx * dx + dy * dy < 1
        nz = np.sqrt(np.clip(1 - dx * dx - dy * dy, 0, 1))
        shade = np.clip(ambient + (1 - ambient) * (-0.4 * dx - 0.5 * dy + 0.77 * nz), 0.15, 1.0)
        patch = img[y0:y1, x0:x1]
        patch[inside] = np.asarray(bgr, np.float32) * shade[inside, None]
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    if rng is not None:
        img = img + rng.normal(0, 2.0, img.shape).astype(np.float32)
    if grey:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    scale = 257.0 if dtype == np.uint16 else 1.0
    return np.clip(img * scale, 0, np.iinfo(dtype).max).round().astype(dtype)


SESSION_TOML = """
[session]
name = "synthetic"
frame_interval_s = {dt}

[rig]
hook_mass_kg = 1.0
main_cable_m = {L1}
suspension_point_m = [{A[0]}, {A[1]}, {A[2]}]
{payload_keys}

[[camera]]
name = "cam0"
source = "{source}"
calibration = "calib/cam0.json"

[[marker]]
name = "hook"
role = "hook"
appearance = "{appearance}"
{hook_colour}
radius_m = 0.06
{payload_marker}
"""


def write_session(folder: Path, frames, dt: float = 0.02, appearance: str = "color",
                  hook_bgr=(40, 40, 200), payload_bgr=(40, 40, 200), double: bool = True,
                  video: str | None = None, counters=None, timestamps=None) -> Path:
    """A session folder with PNG frames (or a video named ``video``) and a calibration JSON.

    frames: list of images; counters: frame counters (default 0..N-1); timestamps: t_s per
    frame, written to timestamps.csv when given. Returns the session folder.
    """
    counters = list(range(len(frames))) if counters is None else list(counters)
    colour = lambda bgr: f"bgr = [{bgr[0]}, {bgr[1]}, {bgr[2]}]" if appearance == "color" else ""  # noqa: E731
    payload_marker = (f'[[marker]]\nname = "payload"\nrole = "payload"\nappearance = "{appearance}"\n'
                      f'{colour(payload_bgr)}\nradius_m = 0.05\n') if double else ""
    source = video or "cam0"
    (folder / "session.toml").write_text(SESSION_TOML.format(
        dt=dt, L1=L1, A=A_W, source=source, appearance=appearance, hook_colour=colour(hook_bgr),
        payload_keys=f"link_cable_m = {L2}\npayload_mass_kg = 1.0" if double else "",
        payload_marker=payload_marker))
    save_calibration(side_camera(), folder / "calib" / "cam0.json")
    if video:
        fourcc = cv2.VideoWriter_fourcc(*"FFV1")
        writer = cv2.VideoWriter(str(folder / video), fourcc, 1 / dt, SIZE, frames[0].ndim == 3)
        for img in frames:
            writer.write(img)
        writer.release()
        ts_path = folder / f"{Path(video).stem}_timestamps.csv"
    else:
        (folder / "cam0").mkdir(parents=True, exist_ok=True)
        for c, img in zip(counters, frames):
            cv2.imwrite(str(folder / "cam0" / f"frame_{c:06d}.png"), img)
        ts_path = folder / "cam0" / "timestamps.csv"
    if timestamps is not None:
        ts_path.write_text("frame,t_s\n" + "".join(f"{c},{t:.6f}\n" for c, t in zip(counters, timestamps)))
    return folder


def rig_frames(t: np.ndarray, rng, hook_bgr=(40, 40, 200), payload_bgr=(40, 40, 200), **kw):
    """Frames of the swinging double pendulum with cables; also the true pixels (N, 2, 2)."""
    cal = side_camera()
    M, K = truth_points(t)
    frames, truth = [], []
    for m, k in zip(M, K):
        frames.append(render(cal, [(m, 0.06, hook_bgr), (k, 0.05, payload_bgr)],
                             cables=[(A_W, m), (m, k)], rng=rng, **kw))
        truth.append(cal.project(np.array([m, k])))
    return frames, np.array(truth)


def board_texture(cols: int, rows: int, px_per_square: int = 40) -> np.ndarray:
    """A chessboard of (cols+1) x (rows+1) squares with a one-square white margin, (H, W) uint8.

    Square (a, b) is black when a + b is even, so the square diagonally outside inner
    corner (0, 0) is black. Board coordinates (square units) map to texture pixels as
    x_px = (x + 2) * px_per_square - 0.5 (inner corner (0, 0) at board (0, 0)).
    """
    s = px_per_square
    img = np.full(((rows + 3) * s, (cols + 3) * s), 235, np.uint8)
    for b in range(rows + 1):
        for a in range(cols + 1):
            if (a + b) % 2 == 0:
                img[(b + 1) * s:(b + 2) * s, (a + 1) * s:(a + 2) * s] = 25
    return img


def board_view(K: np.ndarray, rvec, tvec, cols: int, rows: int, square_m: float, size, rng=None):
    """Image (H, W) uint8 of the board at pose (rvec, tvec) and its true corners (N, 2), index j*cols+i."""
    s = 40
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    # texture px -> board metres -> image: board x = (px + 0.5) / s - 2 squares
    T = np.array([[square_m / s, 0, square_m * (0.5 / s - 2)], [0, square_m / s, square_m * (0.5 / s - 2)],
                  [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec, float)]) @ T
    img = cv2.warpPerspective(board_texture(cols, rows, s), H, size, flags=cv2.INTER_AREA,
                              borderValue=150)
    if rng is not None:
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    j, i = np.mgrid[0:rows, 0:cols]
    obj = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], -1) * square_m
    uv, _ = cv2.projectPoints(obj, np.asarray(rvec, float), np.asarray(tvec, float), K, np.zeros(5))
    return img, uv.reshape(-1, 2)


def random_board_poses(n: int, rng, distance: float = 0.6):
    """n (rvec, tvec) poses of a 9x6 x 25 mm board roughly facing the camera at ``distance`` m."""
    poses = []
    for _ in range(n):
        rvec = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        tvec = np.array([-0.1 + rng.uniform(-0.06, 0.06), -0.06 + rng.uniform(-0.05, 0.05),
                         distance + rng.uniform(-0.1, 0.1)])
        poses.append((rvec, tvec))
    return poses
