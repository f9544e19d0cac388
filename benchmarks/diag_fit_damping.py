"""Where the fit's damping error comes from, over the seeds of a bench_honesty.py folder.

    python benchmarks/diag_fit_damping.py DIR      # DIR: a bench_honesty.py --out folder (free swing)

For every seed the damping is refitted (fit_session, no platform log) from four versions of
the angles, and its z = (value - truth) / std is summarised per angle (rms z, count beyond
2; an honest std gives rms z about 1):

* ``measured``: the run's aligned.csv;
* ``true calibration``: the run's tracks reconstructed through the true calibrations;
* ``true pixels``: the markers' true projections + PIXEL_NOISE_PX white noise, through the
  true calibrations and the UKF + RTS smoother (no tracker, no calibration error);
* ``truth + white``: truth.csv + ANGLE_NOISE_DEG white noise (no reconstruction at all).

``--twin-draws B`` also refits B track-level twins of each run's *fitted* motion (the error
budget's exact projections + the session's pixel noise, through the session's calibrations
and the UKF + RTS smoother) and prints the twins' damping spread against the reported std
and their mean shift from the fitted value (the reconstruction's bias on the damping).

docs/fit.md ("Limits") quotes the results: the std is honest on white angle noise and too
small by the same factor from the reconstruction's own error on exact pixels onwards.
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
from pipeline.error_budget import build_twin, session_pixel_noise  # noqa: E402
from pipeline.error_budget_twin import Twin, exact_tracks  # noqa: E402
from pipeline.report.artifacts import load_results  # noqa: E402
from pipeline.reconstruct import reconstruct  # noqa: E402
from pipeline.session import ANGLES, load_session  # noqa: E402
from pipeline.synth.generate import scenario_motion  # noqa: E402
from pipeline.synth.rig import trajectory_from_samples  # noqa: E402

PIXEL_NOISE_PX, ANGLE_NOISE_DEG = 0.07, 0.03


def true_pixel_tracks(session, tracks: pd.DataFrame, truth: pd.DataFrame, cals: dict, rng) -> pd.DataFrame:
    """The markers' true projections at the run's frames + PIXEL_NOISE_PX white noise (the
    error budget's exact_tracks, on a twin whose motion is the truth)."""
    q = np.radians(truth[[f"{a}_deg" for a in ANGLES]].to_numpy())
    frames = {c: tracks.loc[tracks.camera == c, ["frame", "t_s"]].drop_duplicates("frame") for c in cals}
    twin = Twin(session, cals, scenario_motion(session), trajectory_from_samples(truth.t_s.to_numpy(), q), frames,
                dict.fromkeys(cals, 0.0), dict.fromkeys(cals, False))
    return exact_tracks(twin, sigma_px=dict.fromkeys(cals, PIXEL_NOISE_PX), rng=rng)


def angle_versions(seed: Path, rng) -> tuple[object, dict, dict]:
    """The session, {version: angles DataFrame} and the true damping {angle: value}."""
    session = load_session(seed / "session" / "session.toml")
    truth = pd.read_csv(seed / "session" / "truth" / "truth.csv")
    damping = json.loads((seed / "session" / "truth" / "truth.json").read_text())["model"]["damping"]
    tracks = pd.read_csv(seed / "results" / "tracks.csv")
    true_cals = {c.name: load_calibration(seed / "session" / "truth" / f"{c.name}.json") for c in session.cameras}
    measured = pd.read_csv(seed / "results" / "aligned.csv")
    white = measured[["t_s"]].copy()
    on_grid = truth.set_index(np.round(truth.t_s, 6)).reindex(np.round(white.t_s, 6))
    for a in ANGLES:
        white[f"{a}_deg"] = on_grid[f"{a}_deg"].to_numpy() + rng.normal(0.0, ANGLE_NOISE_DEG, len(white))
        white[f"{a}_std_deg"] = ANGLE_NOISE_DEG
    versions = {
        "measured": measured,
        "true calibration": reconstruct(session, tracks, true_cals).angles,
        "true pixels": reconstruct(session, true_pixel_tracks(session, tracks, truth, true_cals, rng), true_cals,
                                   sphere_correction=False, calibration_std=False).angles,
        "truth + white": white,
    }
    return session, versions, dict(zip(ANGLES, damping))


def damping_fit(session, angles: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The fitted damping (4,) and its reported std (4,), theta1 psi1 theta2 psi2."""
    params = fit_session(session, angles, None, None).to_json()["parameters"]
    rows = [params[f"rig.damping.{a}_n_m_s"] for a in ANGLES]
    return np.array([r["value"] for r in rows]), np.array([r["std"] for r in rows])


def damping_z(session, angles: pd.DataFrame, truth: dict) -> list[float]:
    value, std = damping_fit(session, angles)
    return list((value - np.array([truth[a] for a in ANGLES])) / std)


def twin_draws(seed: Path, draws: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(spread / reported std, mean shift / reported std), (4,) each, of the damping refitted
    from `draws` track-level twins of the run's fitted motion."""
    session = load_session(seed / "session" / "session.toml")
    res = load_results(seed / "results", session)
    value, std = damping_fit(session, res.aligned)
    twin, _ = build_twin(session, res, np.inf)
    sigma = session_pixel_noise(session, res.tracks, twin.calibrations)
    fits = np.array([damping_fit(session, reconstruct(session, exact_tracks(twin, sigma_px=sigma, rng=rng),
                                                      twin.calibrations).angles)[0] for _ in range(draws)])
    return fits.std(axis=0, ddof=1) / std, (fits.mean(axis=0) - value) / std


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a bench_honesty.py --out folder")
    parser.add_argument("--twin-draws", type=int, default=0, help="twins refitted per seed (0: none)")
    args = parser.parse_args()
    rng = np.random.default_rng(3)
    z: dict[str, list] = {}
    twins = []
    for seed in sorted(args.folder.glob("seed_*")):
        session, versions, truth = angle_versions(seed, rng)
        for name, angles in versions.items():
            z.setdefault(name, []).append(damping_z(session, angles, truth))
        if args.twin_draws > 1:
            twins.append(twin_draws(seed, args.twin_draws, rng))
    for name, rows in z.items():
        arr = np.array(rows)
        print(f"{name:17s} rms z {' / '.join(f'{v:.2f}' for v in np.sqrt((arr ** 2).mean(axis=0)))}"
              f"  (theta1 psi1 theta2 psi2), beyond 2: {int((np.abs(arr) > 2).sum())} of {arr.size}")
    if twins:
        spread, shift = (np.array(v) for v in zip(*twins))
        print(f"twins: spread / std median {' / '.join(f'{v:.2f}' for v in np.median(spread, axis=0))}, "
              f"mean shift / std median {' / '.join(f'{v:+.2f}' for v in np.median(shift, axis=0))}")


if __name__ == "__main__":
    main()
