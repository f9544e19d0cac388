"""Score a results folder against the truth of a synthetic session (its truth/ folder).

    /work/venv/bin/python benchmarks/score_truth.py SESSION RESULTS [--json OUT]

Prints, per angle: RMSE against truth.csv, the rms reported std and its ratio to the RMSE,
the share of frames within 2 std, the error budget's predicted error over the actual RMSE;
the alignment's offset and drift errors (in their std); each fitted parameter against the
truth with its z-score. The figures of docs/benchmarks.md and the closing notes come from it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ANGLES = ("theta1", "psi1", "theta2", "psi2")
DAMPING = {f"rig.damping.{a}_n_m_s": i for i, a in enumerate(ANGLES)}


def angle_scores(truth: pd.DataFrame, angles: pd.DataFrame) -> dict:
    """Per angle: rmse_deg, std_deg (rms), std_ratio, within_2std, estimated share."""
    t = truth.set_index(np.round(truth.t_s, 6))
    out = {}
    for a in ANGLES:
        est = angles[np.isfinite(angles[f"{a}_deg"])]
        if est.empty:  # a single pendulum's payload angles
            continue
        ref = t[f"{a}_deg"].reindex(np.round(est.t_s, 6)).to_numpy()
        ok = np.isfinite(ref)
        err = est[f"{a}_deg"].to_numpy()[ok] - ref[ok]
        std = est[f"{a}_std_deg"].to_numpy()[ok]
        rmse = float(np.sqrt(np.mean(err ** 2)))
        rms_std = float(np.sqrt(np.mean(std ** 2)))
        out[a] = {"rmse_deg": rmse, "std_deg": rms_std, "std_ratio": rms_std / rmse,
                  "within_2std": float(np.mean(np.abs(err) <= 2 * std)), "estimated": float(ok.sum() / len(truth))}
    return out


def fit_scores(truth_json: dict, fit: dict) -> dict:
    """Per free parameter with a known truth: value, std, truth, relative error, z."""
    model = truth_json["model"]
    known = {**{k: model["damping"][i] for k, i in DAMPING.items()}, "antiswing.k_l": model["k_l"],
             "antiswing.pretension_n": model["pretension_n"]}
    out = {}
    for name, p in fit["parameters"].items():
        if p.get("free") and name in known:
            true = known[name]
            out[name] = {"value": p["value"], "std": p["std"], "truth": true,
                         "rel_error": (p["value"] - true) / true if true else float("nan"),
                         "z": (p["value"] - true) / p["std"] if p["std"] else float("nan")}
    return out


def score(session: Path, results: Path) -> dict:
    truth_json = json.loads((session / "truth" / "truth.json").read_text())
    out = {"angles": angle_scores(pd.read_csv(session / "truth" / "truth.csv"), pd.read_csv(results / "angles.csv"))}
    align = results / "alignment.json"
    if align.exists() and truth_json.get("offset_s") is not None:
        a = json.loads(align.read_text())
        out["alignment"] = {"offset_error_ms": 1e3 * (a["offset_s"] - truth_json["offset_s"]),
                            "offset_std_ms": 1e3 * a["offset_std_s"],
                            "drift_error_ppm": a["drift_ppm"] - truth_json["drift_ppm"], "drift_std_ppm": a["drift_std_ppm"]}
        if a.get("t_mid_s") is not None:  # the clock where the record is (offset_s extrapolates the drift to t = 0)
            tm = a["t_mid_s"]
            mid = lambda o, d: o + (1 + d * 1e-6) * tm  # noqa: E731
            out["alignment"]["mid_error_ms"] = 1e3 * (mid(a["offset_s"], a["drift_ppm"])
                                                      - mid(truth_json["offset_s"], truth_json["drift_ppm"]))
            out["alignment"]["mid_std_ms"] = 1e3 * a["offset_std_mid_s"]
    if (results / "fit.json").exists():
        out["fit"] = fit_scores(truth_json, json.loads((results / "fit.json").read_text()))
    if (results / "error_budget.json").exists():
        budget = json.loads((results / "error_budget.json").read_text())["angles"]
        for a in set(out["angles"]) & set(budget):
            out["angles"][a]["budget_ratio"] = budget[a]["total_deg"] / out["angles"][a]["rmse_deg"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path)
    parser.add_argument("results", type=Path)
    parser.add_argument("--json", type=Path, help="also write the scores here")
    args = parser.parse_args()
    s = score(args.session, args.results)
    for a, v in s["angles"].items():
        print(f"{a:7s} rmse {v['rmse_deg']:.4f} deg  std {v['std_deg']:.4f} (ratio {v['std_ratio']:.2f})  "
              f"within 2 std {100 * v['within_2std']:.1f} %  estimated {100 * v['estimated']:.1f} %  "
              f"budget/actual {v.get('budget_ratio', float('nan')):.2f}")
    if "alignment" in s:
        al = s["alignment"]
        mid = (f"; at the record's middle {al['mid_error_ms']:+.2f} ms (std {al['mid_std_ms']:.2f})"
               if "mid_error_ms" in al else "")
        print(f"offset error {al['offset_error_ms']:+.2f} ms (std {al['offset_std_ms']:.2f}); "
              f"drift error {al['drift_error_ppm']:+.1f} ppm (std {al['drift_std_ppm']:.1f}){mid}")
    for name, p in s.get("fit", {}).items():
        print(f"{name:28s} {p['value']:.4f} +- {p['std']:.4f}  truth {p['truth']:.4f}  "
              f"error {100 * p['rel_error']:+.1f} %  z {p['z']:+.2f}")
    if args.json:
        args.json.write_text(json.dumps(s, indent=2))


if __name__ == "__main__":
    sys.exit(main())
