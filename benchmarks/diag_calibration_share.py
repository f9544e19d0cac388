"""The calibration share of the angles' std against the error the calibration really causes.

    python benchmarks/diag_calibration_share.py DIR [DIR ...]   # bench_honesty.py --out folders

One session's calibration error is one draw, so its std / RMSE says little; over many seeds
the share must be right. Every seed's tracks.csv is reconstructed twice, with the run's own
calibrations (as the pipeline uses them: refined where refined) and with the true ones of
truth/; the difference is the angle error the calibration causes. Per seed and angle: its rms
against the rms `*_std_calib_deg`; then over the seeds the ensemble ratio (rms error / rms
std), the median per-seed ratio and the share of seeds within [0.5, 2]. docs/reconstruction.md
quotes the result.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.io import load_calibration  # noqa: E402
from pipeline.reconstruct import reconstruct  # noqa: E402
from pipeline.session import ANGLES, load_session  # noqa: E402
from pipeline.stages import Context  # noqa: E402
from seed_dirs import seed_folders  # noqa: E402


def seed_ratios(seed: Path) -> list[tuple[float, float]]:
    """(rms calibration-caused error, rms calib std) per angle of one seed, deg."""
    session = load_session(seed / "session" / "session.toml")
    ctx = Context(session=session, out=seed / "results")
    tracks, plog, alignment = ctx.csv("tracks.csv"), ctx.platform_log(), ctx.json("alignment.json")
    own = reconstruct(session, tracks, ctx.calibrations(), plog, alignment).angles
    true = {c.name: load_calibration(seed / "session" / "truth" / f"{c.name}.json") for c in session.cameras}
    exact = reconstruct(session, tracks, true, plog, alignment, calibration_std=False).angles
    return [(float(np.sqrt(np.nanmean((own[f"{a}_deg"] - exact[f"{a}_deg"]) ** 2))),
             float(np.sqrt(np.nanmean(own[f"{a}_std_calib_deg"] ** 2)))) for a in ANGLES]


def main() -> None:
    rows = []
    for seed in seed_folders(__doc__.splitlines()[0]):
        rows.append(seed_ratios(seed))
        print(f"{seed.parent.name}/{seed.name}: " + "  ".join(
            f"{a} {e:.4f} / {s:.4f}" for a, (e, s) in zip(ANGLES, rows[-1])), flush=True)
    err, std = np.array(rows)[..., 0], np.array(rows)[..., 1]  # (seeds, 4)
    ratio = err / std
    for i, a in enumerate(ANGLES):
        inside = np.mean((ratio[:, i] >= 0.5) & (ratio[:, i] <= 2.0))
        print(f"{a}: ensemble {np.sqrt(np.mean(err[:, i] ** 2) / np.mean(std[:, i] ** 2)):.2f}, per-seed median "
              f"{np.median(ratio[:, i]):.2f}, within [0.5, 2]: {100 * inside:.0f} % of {len(rows)} seeds")


if __name__ == "__main__":
    main()
