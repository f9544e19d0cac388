"""Does the tracker's lag bias the fit? Track errors against the truth, and refits without them.

    python benchmarks/diag_track_lag.py SESSION RESULTS [--gop 12]

For a synthetic session (truth/ beside it) and a finished run of it (tracks.csv,
alignment.json): every ok track position is compared with the true apparent centre of its
marker sphere (ukf_model.sphere_image_centre through the true calibration, averaged over
the exposure). Per camera, marker and axis it prints the error's mean, rms, lag-1
autocorrelation and its *lead* tau (ms): the error's regression on the true pixel velocity
(measured = true(t + tau)); then tau per frame of the codec's group of pictures (frame
counter modulo --gop). Finally the damping is refitted from the tracks through the true
calibrations three times: as tracked, with each track's velocity-proportional error (tau)
removed, and with the exact apparent centres plus white noise of the tracks' own rms.
docs/fit.md ("Limits") quotes the result for the sea5 sample.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.io import load_calibration  # noqa: E402
from pipeline.fit import fit_session  # noqa: E402
from pipeline.reconstruct import reconstruct  # noqa: E402
from pipeline.session import ANGLES, load_session  # noqa: E402
from pipeline.stages import Context  # noqa: E402
from pipeline.synth.generate import scenario_motion  # noqa: E402
from pipeline.synth.rig import exposure_times, rig_states, trajectory_from_samples  # noqa: E402
from pipeline.ukf_model import sphere_image_centre  # noqa: E402

EXPOSURE_SUBSTEPS = 9


def true_centres(session, tracks: pd.DataFrame, cals: dict, truth: pd.DataFrame) -> pd.DataFrame:
    """tracks plus u_true, v_true (px): each marker's true apparent centre at its frame."""
    traj = trajectory_from_samples(truth.t_s.to_numpy(), np.radians(truth[[f"{a}_deg" for a in ANGLES]].to_numpy()))
    motion, names = scenario_motion(session), [m.name for m in session.markers]
    radii = np.array([m.radius_m for m in session.markers])
    parts = []
    for cam in session.cameras:
        cal, rows = cals[cam.name], tracks[tracks.camera == cam.name]
        counters = np.unique(rows.frame.to_numpy())
        sub = np.concatenate([exposure_times(k * session.frame_interval_s, cam.exposure_s, EXPOSURE_SUBSTEPS)
                              for k in counters])
        P = rig_states(session, motion, traj, sub).centres  # (N * substeps, markers, 3)
        app = sphere_image_centre(cal.R, cal.tvec, P.reshape(-1, 3), np.tile(radii, len(sub)))
        uv = cal.project(app).reshape(len(counters), EXPOSURE_SUBSTEPS, len(names), 2).mean(axis=1)
        table = pd.DataFrame({"frame": np.repeat(counters, len(names)), "marker": np.tile(names, len(counters)),
                              "u_true": uv[..., 0].ravel(), "v_true": uv[..., 1].ravel()})
        parts.append(rows.merge(table, on=["frame", "marker"], how="left"))
    out = pd.concat(parts, ignore_index=True)
    return out.assign(du=out.u_px - out.u_true, dv=out.v_px - out.v_true)


def _series(data: pd.DataFrame):
    """(camera, marker, axis, rows sorted by frame, error (n,), true velocity (n,) px/s) per ok track axis."""
    for (cam, marker), g in data[data.status == "ok"].groupby(["camera", "marker"]):
        g = g.sort_values("frame")
        for axis in "uv":
            yield cam, marker, axis, g, g[f"d{axis}"].to_numpy(), np.gradient(g[f"{axis}_true"].to_numpy(),
                                                                                g.t_s.to_numpy())


def lead_s(err: np.ndarray, vel: np.ndarray) -> float:
    """tau (s) of err = bias + tau * vel, least squares (the bias is the sphere-centre and shading
    error, not a lag)."""
    return float(np.polyfit(vel, err, 1)[0])


def report_errors(data: pd.DataFrame, gop: int) -> None:
    by_phase: dict[int, list] = {}
    for cam, marker, axis, g, err, vel in _series(data):
        r1 = np.corrcoef(err[:-1], err[1:])[0, 1]
        print(f"{cam}/{marker} {axis}: mean {err.mean():+.3f} px, rms {err.std():.3f} px, lag-1 autocorrelation "
              f"{r1:.2f}, lead {1e3 * lead_s(err, vel):+.2f} ms")
        for phase in range(gop):
            sel = g.frame.to_numpy() % gop == phase
            by_phase.setdefault(phase, []).append((err[sel], vel[sel]))
    leads = [1e3 * lead_s(np.concatenate([e for e, _ in v]), np.concatenate([w for _, w in v]))
             for _, v in sorted(by_phase.items())]
    print(f"lead (ms) by frame counter modulo {gop}, all tracks: " + " ".join(f"{x:+.1f}" for x in leads))


def variant(data: pd.DataFrame, kind: str, rng: np.random.Generator) -> pd.DataFrame:
    """tracks.csv rows: 'tracked' as is, 'lag removed' minus tau * velocity, 'exact + white'."""
    out = data.copy()
    for _, _, axis, g, err, vel in _series(data):
        if kind == "lag removed":
            err = err - lead_s(err, vel) * vel
        elif kind == "exact + white":
            err = rng.normal(0.0, err.std(), len(err))
        out.loc[g.index, f"{axis}_px"] = g[f"{axis}_true"].to_numpy() + err
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path)
    parser.add_argument("results", type=Path)
    parser.add_argument("--gop", type=int, default=12, help="the codec's group of pictures (OpenCV's mp4v: 12)")
    args = parser.parse_args()
    session = load_session(args.session)
    ctx = Context(session=session, out=args.results)
    plog, alignment = ctx.platform_log(), ctx.json("alignment.json")
    truth_dir = session.path / "truth"
    true_damping = json.loads((truth_dir / "truth.json").read_text())["model"]["damping"]
    cals = {c.name: load_calibration(truth_dir / f"{c.name}.json") for c in session.cameras}
    data = true_centres(session, ctx.csv("tracks.csv"), cals, pd.read_csv(truth_dir / "truth.csv"))
    report_errors(data, args.gop)
    rng = np.random.default_rng(1)
    print("damping, truth " + " / ".join(f"{d:g}" for d in true_damping))
    for kind in ("tracked", "lag removed", "exact + white"):
        angles = reconstruct(session, variant(data, kind, rng), cals, plog, alignment, calibration_std=False)
        p = fit_session(session, angles.aligned, plog, alignment).to_json()["parameters"]
        cells = [p[f"rig.damping.{a}_n_m_s"] for a in ANGLES]
        z = [(c["value"] - d) / c["std"] for c, d in zip(cells, true_damping)]
        print(f"{kind:14s} " + "  ".join(f"{a} {c['value']:.3f} ± {c['std']:.3f} (z {zi:+.1f})"
                                         for a, c, zi in zip(ANGLES, cells, z)))


if __name__ == "__main__":
    main()
