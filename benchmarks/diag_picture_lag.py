"""What taking out the codec's picture lag does, over the seeds of a bench_honesty.py folder.

    python benchmarks/diag_picture_lag.py DIR      # DIR: a bench_honesty.py --out folder (video sessions)

For every seed the run's own results (alignment.json, fit.json: made with the picture-lag
correction of pipeline/codec_lag.py when tracks.csv has picture types) are compared with a
re-run of alignment, reconstruction and fit from the same tracks.csv without its ``picture``
column (no correction): per seed the alignment's offset and drift errors in their std, and
every damping's and k_l's z = (value - truth) / std; then the rms z over seeds. docs/fit.md
quotes the result for 30 s sea5 sessions.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.align import estimate_alignment  # noqa: E402
from pipeline.fit import fit_session  # noqa: E402
from pipeline.reconstruct import reconstruct  # noqa: E402
from pipeline.session import ANGLES, load_session  # noqa: E402
from pipeline.stages import Context  # noqa: E402

PARAMETERS = [f"rig.damping.{a}_n_m_s" for a in ANGLES] + ["antiswing.k_l"]


def z_scores(alignment: dict, fit: dict, truth: dict) -> list[float]:
    """offset z, drift z, then the z of every PARAMETERS entry."""
    out = [(alignment["offset_s"] - truth["offset_s"]) / alignment["offset_std_s"],
           (alignment["drift_ppm"] - truth["drift_ppm"]) / alignment["drift_std_ppm"]]
    model = truth["model"]
    values = dict(zip(PARAMETERS, [*model["damping"], model["k_l"]]))
    for name in PARAMETERS:
        p = fit["parameters"][name]
        out.append((p["value"] - values[name]) / p["std"])
    return out


def without_pictures(ctx: Context) -> tuple[dict, dict]:
    """alignment.json and fit.json content re-made from tracks.csv without its picture column."""
    tracks = ctx.csv("tracks.csv").drop(columns="picture", errors="ignore")
    cals, plog = ctx.calibrations(), ctx.platform_log()
    alignment = estimate_alignment(ctx.session, tracks, cals, plog).to_json()
    angles = reconstruct(ctx.session, tracks, cals, plog, alignment).aligned
    return alignment, fit_session(ctx.session, angles, plog, alignment).to_json()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a bench_honesty.py --out folder")
    args = parser.parse_args()
    names = ["offset", "drift", *ANGLES, "k_l"]
    rows: dict[str, list] = {"with the correction": [], "without": []}
    for seed in sorted(args.folder.glob("seed_*")):
        session = load_session(seed / "session" / "session.toml")
        ctx = Context(session=session, out=seed / "results")
        truth = json.loads((seed / "session" / "truth" / "truth.json").read_text())
        rows["with the correction"].append(z_scores(ctx.json("alignment.json"), ctx.json("fit.json"), truth))
        rows["without"].append(z_scores(*without_pictures(ctx), truth))
        for label, z in rows.items():
            print(f"{seed.name} {label:20s} " + " ".join(f"{n} {v:+.2f}" for n, v in zip(names, z[-1])), flush=True)
    for label, z in rows.items():
        rms = np.sqrt(np.mean(np.square(z), axis=0))
        print(f"rms z, {label:20s} " + " ".join(f"{n} {v:.2f}" for n, v in zip(names, rms)))


if __name__ == "__main__":
    main()
