"""Where the world board's pose error lies, against the covariance the std propagates.

    python benchmarks/diag_board_pose.py DIR [DIR ...]   # bench_honesty.py --out folders

Each seed's world-board image is solved again with the camera's *true* intrinsics, so the pose
error is the board's alone. Per camera: the error's Mahalanobis² / 6 under the white corner noise
(sigma² (J'J)^-1, sigma from the PnP RMS) and under the pipeline's model (white + a shift of the
whole board image, reconstruct_std.BOARD_SHIFT_PX), and the rig's pixels moved by the error against
what each model predicts. Then, pooled: the error's mean z² along each eigen-direction of the white
covariance (best-determined first) and the share of the rig's pixel variance each direction carries.
docs/reconstruction.md ("Where the world board's extra error lies") quotes the result.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.extrinsics import solve_extrinsics  # noqa: E402
from calibration.io import load_calibration  # noqa: E402
from pipeline.model.geometry import rig_points  # noqa: E402
from pipeline.reconstruct_std import BOARD_SHIFT_PX, _projection_jacobian, board_corners  # noqa: E402
from pipeline.session import load_session  # noqa: E402
from seed_dirs import seed_folders  # noqa: E402

SWING = np.radians(np.linspace(-10.0, 10.0, 5))  # the rig's poses whose pixels are compared


def rig_positions(session) -> np.ndarray:
    """Hook and payload centres (P, 3) over a grid of swings of +-10 deg."""
    q = np.array([[a, b, c, d] for a in SWING for b in SWING for c in SWING[::2] for d in SWING[::2]])
    A = np.tile(np.asarray(session.rig.suspension_point_m, float), (len(q), 1))
    hook, payload = rig_points(A, q, session.rig.main_cable_m, session.rig.link_cable_m)
    return np.vstack([hook, payload])


def camera_check(session, camera, truth_dir: Path) -> dict:
    """Pose error (6,), the two models' covariances (6, 6) and the rig's pixel Jacobian (2P, 6)."""
    true = load_calibration(truth_dir / f"{camera.name}.json")
    found = solve_extrinsics(camera, session.board, true.K, np.asarray(true.dist, float))
    error = np.r_[found.rvec - np.ravel(true.rvec), found.tvec - np.ravel(true.tvec)]
    J = _projection_jacobian(true, board_corners(session, camera.name))[:, :6]
    info_inv = np.linalg.inv(J.T @ J)
    white = found.rms_px**2 * J.shape[0] / 2 / (J.shape[0] - 6) * info_inv
    shifted = info_inv @ J.T @ np.tile(np.eye(2), (J.shape[0] // 2, 1))
    rig = _projection_jacobian(dataclasses.replace(true, rvec=found.rvec, tvec=found.tvec), rig_positions(session))
    return {"error": error, "white": white, "model": white + BOARD_SHIFT_PX**2 * shifted @ shifted.T,
            "rig": rig[:, :6]}


def main() -> None:
    checks = []
    for seed in seed_folders(__doc__.splitlines()[0]):
        session = load_session(seed / "session" / "session.toml")
        for camera in session.cameras:
            c = camera_check(session, camera, seed / "session" / "truth")
            moved = np.mean((c["rig"] @ c["error"]) ** 2)
            line = [f"{seed.name} {camera.name}: rig moved {np.sqrt(moved):.3f} px"]
            for name in ("white", "model"):
                c[name + "_maha"] = c["error"] @ np.linalg.solve(c[name], c["error"]) / 6
                c[name + "_rig"] = np.mean(np.einsum("ij,jk,ik->i", c["rig"], c[name], c["rig"]))
                line.append(f"{name}: predicted {np.sqrt(c[name + '_rig']):.3f} px, Mahalanobis^2/6 {c[name + '_maha']:.2f}")
            c["moved"] = moved
            checks.append(c)
            print("; ".join(line), flush=True)
    for name in ("white", "model"):
        ratio = np.sqrt(sum(c["moved"] for c in checks) / sum(c[name + "_rig"] for c in checks))
        print(f"{name}: mean Mahalanobis^2/6 {np.mean([c[name + '_maha'] for c in checks]):.2f}, "
              f"rig pixels actual / predicted {ratio:.2f}")
    z2, share = [], []
    for c in checks:
        lam, V = np.linalg.eigh(c["white"])
        z2.append((V.T @ c["error"]) ** 2 / lam)
        feel = np.array([np.mean((c["rig"] @ V[:, i]) ** 2) * lam[i] for i in range(6)])
        share.append(feel / feel.sum())
    print("white eigen-directions, best-determined first: mean z^2", np.round(np.mean(z2, axis=0), 2),
          "; share of the rig's pixel variance", np.round(np.mean(share, axis=0), 3))


if __name__ == "__main__":
    main()
