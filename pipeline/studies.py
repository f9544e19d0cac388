"""`python -m pipeline studies`: the paper's simulation studies (Figs. 5-9) re-run on this model.

Each study is a list of cases (label, params, motion, q0); every case is simulated for
DURATION_S, drawn into one PNG per study (angles in degrees) and summarised in a metrics
table (peak |angle|, swing reduction %, settling time; definitions in docs/model.md),
written as studies.csv and studies.md into the output folder. Parameters the paper does
not give are chosen as documented in docs/paper-comparison.md.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.io_utils import atomic_path, write_csv_atomic, write_text_atomic  # noqa: E402
from pipeline.model import (ModelParams, crane_points, natural_frequencies, settling_time_s,  # noqa: E402
                            simulate, sinusoidal_motion, still_motion, swing_reduction_percent)
from pipeline.session import ANGLES, SEA_STATES, Excitation  # noqa: E402

log = logging.getLogger(__name__)

DURATION_S = 80.0
DT_S = 0.03
SETTLING_BAND_DEG = 1.0
# The paper's simulation rig: m1 = 5 kg, m2 = 10 kg, L_AM = 1.5 m, boom alpha = 10 deg, beta = 45 deg.
_PTS = crane_points(np.radians(10), np.radians(45), 1.7, 0.32, 0.25, 0.75, 1.2)
PAPER_RIG = ModelParams(m1=5.0, m2=10.0, L1=1.5, L2=0.5, A_S=_PTS["A"], C_S=_PTS["C"], J_S=_PTS["J"], Q_S=_PTS["Q"],
                        damping=np.array([0.05, 0.05, 0.02, 0.02]))
Q_10 = np.radians([10.0, 10.0, 10.0, 10.0])


def _device(k_l: float) -> ModelParams:
    return dataclasses.replace(PAPER_RIG, antiswing_enabled=True, k_l=k_l, pretension_n=0.0)


def study_cases() -> dict[str, list[tuple]]:
    """{study: [(label, params, motion, q0 (4,) rad)]} for Figs. 5-9."""
    still = still_motion()
    single = dataclasses.replace(PAPER_RIG, m2=None, L2=None)
    lower = dataclasses.replace(PAPER_RIG, m2=None, L2=None, m1=PAPER_RIG.m2, L1=PAPER_RIG.L2)
    q5 = np.radians([10.0, 0.0, 20.0, 0.0])
    w_n = natural_frequencies(PAPER_RIG)["in_plane"][0]
    sea5 = SEA_STATES[5]
    return {
        "fig5_coupling": [("A: hook alone", single, still, q5), ("B: hook, coupled", PAPER_RIG, still, q5),
                          ("C: payload alone", lower, still, np.array([q5[2], 0, 0, 0])),
                          ("D: payload, coupled", PAPER_RIG, still, q5)],
        "fig6_main_cable": [(f"L1 = {L} m", dataclasses.replace(PAPER_RIG, L1=float(L)), still, q5) for L in (1, 3, 5, 7, 9)],
        "fig7_k_l": [("no device", PAPER_RIG, still, Q_10)] + [(f"K_l = {k}", _device(k), still, Q_10)
                                                              for k in (0.05, 0.1, 0.15)],
        "fig8_excitation": [(f"{r} w_n", PAPER_RIG, sinusoidal_motion(Excitation(sea5[0], sea5[1], 2 * np.pi / (r * w_n),
                                                                                   2 * np.pi / (r * w_n))), Q_10)
                            for r in (0.6, 0.8, 1.0, 1.2)],
        "fig9_sea_states": [(f"sea {s}{tag}", prm, sinusoidal_motion(Excitation(*SEA_STATES[s], sea_state=s)), Q_10)
                            for s in (4, 5, 6) for tag, prm in (("", _device(0.05)), (", no device", PAPER_RIG))],
    }


def case_metrics(t: np.ndarray, q_deg: np.ndarray) -> dict[str, float]:
    """Peak |angle|, reduction % and settling time (1 deg band) per angle; q_deg (N, 4)."""
    out = {}
    for k, name in enumerate(ANGLES):
        a = q_deg[:, k]
        if np.all(np.isnan(a)):
            continue
        out[f"{name}_peak_deg"] = float(np.nanmax(np.abs(a)))
        out[f"{name}_reduction_pct"] = swing_reduction_percent(t, a)
        out[f"{name}_settling_s"] = settling_time_s(t, a, band_deg=SETTLING_BAND_DEG)
    return out


def run_study(name: str, cases: list[tuple], out_dir: Path) -> list[dict]:
    """Simulate one study's cases, draw its PNG, return its metric rows."""
    t = np.arange(0.0, DURATION_S + 1e-9, DT_S)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    rows = []
    for label, params, motion, q0 in cases:
        r = simulate(params, motion, q0, np.zeros(4), t, with_forces=False)
        q_deg = np.degrees(r.q)
        rows.append({"study": name, "case": label, **case_metrics(t, q_deg)})
        for k, ax in enumerate(axes.flat):
            ax.plot(t, q_deg[:, k], lw=0.9, label=label)
    for k, ax in enumerate(axes.flat):
        ax.set_ylabel(f"{ANGLES[k]} (deg)")
        ax.grid(alpha=0.3)
    axes[1, 0].set_xlabel("t (s)")
    axes[1, 1].set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(name)
    fig.tight_layout()
    with atomic_path(out_dir / f"{name}.png") as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    log.info("study %s: %d cases", name, len(cases))
    return rows


def run_studies(out_dir: Path, only: tuple[str, ...] | None = None) -> pd.DataFrame:
    """Run the studies (all, or those named in ``only``); write PNGs, studies.csv, studies.md."""
    out_dir = Path(out_dir)
    rows = []
    for name, cases in study_cases().items():
        if only is None or name in only:
            rows += run_study(name, cases, out_dir)
    table = pd.DataFrame(rows)
    write_csv_atomic(out_dir / "studies.csv", table)
    write_text_atomic(out_dir / "studies.md", _markdown(table))
    return table


def _markdown(table: pd.DataFrame) -> str:
    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in table.iterrows():
        lines.append("| " + " | ".join(v if isinstance(v, str) else f"{v:.3g}" for v in row) + " |")
    return "\n".join(lines) + "\n"
