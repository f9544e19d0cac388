"""Write notebooks/walkthrough.ipynb from the cells below (no outputs), so the notebook stays clean.

Run: python notebooks/make_walkthrough.py   (tests/test_notebook.py checks the file is current)
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

NOTEBOOK = Path(__file__).with_name("walkthrough.ipynb")

CELLS = [
    ("md", """# Walkthrough: one shipped sample, stage by stage

Each step below calls the stage function that `python -m pipeline run` calls (see
docs/architecture.md), on a shortened copy of a shipped sample so the notebook runs in a
minute or two. The sample is only read; everything is written to a temporary folder."""),
    ("code-parameters", """# Parameters: which shipped sample, and how many seconds of it (from the start)
SAMPLE = "sea5_antiswing"
DURATION_S = 3.0"""),
    ("code", """import dataclasses
import logging
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

ROOT = Path.cwd() if (Path.cwd() / "pipeline").is_dir() else Path.cwd().parent
sys.path.insert(0, str(ROOT))
logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")

from calibration import calibrate_camera
from calibration.io import save_calibration
from pipeline.align import estimate_alignment
from pipeline.error_budget import estimate_error_budget
from pipeline.fit import fit_session
from pipeline.io_utils import write_csv_atomic, write_json_atomic
from pipeline.platform_log import read_platform_log
from pipeline.reconstruct import reconstruct
from pipeline.report import write_report
from pipeline.session import ANGLES, load_session
from pipeline.session_copy import shortened_copy
from pipeline.track import track_session

%matplotlib inline
WORK = Path(tempfile.mkdtemp(prefix="walkthrough-"))
session = load_session(shortened_copy(ROOT / "sample_data" / SAMPLE / "session", WORK / SAMPLE, DURATION_S))
OUT = WORK / "results"  # the artifacts, as `python -m pipeline run` would write them
session.name, [c.name for c in session.cameras], [m.name for m in session.markers]"""),
    ("md", """## 1. Calibration
A calibration JSON wins when given; otherwise intrinsics come from the board images and the
world pose from one board image (docs/session-format.md)."""),
    ("code", """calibrations = {cam.name: calibrate_camera(session, cam) for cam in session.cameras}
for name, cal in calibrations.items():
    save_calibration(cal, OUT / "calibration" / f"{name}.json")
pd.DataFrame({n: {"fx": c.K[0, 0], "fy": c.K[1, 1], "rms_px": c.rms_px} for n, c in calibrations.items()}).T"""),
    ("md", "## 2. Tracking\nOne row per frame, camera and marker; a frame that cannot be read is `missing`."),
    ("code", """tracks = track_session(session, calibrations)
write_csv_atomic(OUT / "tracks.csv", tracks)
tracks.groupby(["camera", "marker", "status"]).size().unstack(fill_value=0)"""),
    ("code", """fig, ax = plt.subplots(figsize=(8, 3))
for (cam, marker), g in tracks[tracks["status"] == "ok"].groupby(["camera", "marker"]):
    ax.plot(g["t_s"], g["u_px"], ".", ms=2, label=f"{cam} {marker} u")
ax.set_xlabel("camera time (s)"); ax.set_ylabel("u (px)"); ax.legend(fontsize=7);"""),
    ("md", """## 3. Clock alignment
The platform log's clock against the camera clock. A few seconds of a 14.8 s roll are too
periodic to find the offset within the session's ±20 s search (the stage then refuses, rather
than guess), so for this excerpt the search is narrowed to ±1 s around 3 s, as a lab engineer
would do in `[alignment]` for a short recording."""),
    ("code", """platform_log = read_platform_log(session.platform.log) if session.platform.log else None
if DURATION_S < 20:
    session = dataclasses.replace(session, alignment=dataclasses.replace(session.alignment, offset_s=3.0, search_s=1.0))
alignment = estimate_alignment(session, tracks, calibrations, platform_log).to_json()
write_json_atomic(OUT / "alignment.json", alignment)
alignment"""),
    ("md", "## 4. Reconstruction\nThe four swing angles with their 1-sigma uncertainty, against the generator's truth when present."),
    ("code", """rec = reconstruct(session, tracks, calibrations, platform_log, alignment)
write_csv_atomic(OUT / "angles.csv", rec.angles)
write_csv_atomic(OUT / "aligned.csv", rec.aligned)
truth_csv = session.path / "truth" / "truth.csv"
truth = pd.read_csv(truth_csv) if truth_csv.exists() else None
fig, axes = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
for ax, a in zip(axes, ANGLES):
    ax.plot(rec.angles["t_s"], rec.angles[f"{a}_deg"], label="measured")
    if truth is not None:
        ax.plot(truth["t_s"], truth[f"{a}_deg"], "k--", lw=0.8, label="truth")
    ax.set_ylabel(f"{a} (deg)")
axes[0].legend(fontsize=7); axes[-1].set_xlabel("camera time (s)");"""),
    ("md", "## 5. Model fit\nThe model's free parameters fitted to the measured angles; fit % per angle."),
    ("code", """fit = fit_session(session, rec.aligned, platform_log, alignment)
fit_json = fit.to_json()
write_csv_atomic(OUT / "simulation.csv", fit.simulation)
write_json_atomic(OUT / "fit.json", fit_json)
pd.DataFrame(fit_json["metrics"]).T"""),
    ("code", """fig, axes = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
for ax, a in zip(axes, ANGLES):
    ax.plot(rec.aligned["t_s"], rec.aligned[f"{a}_deg"], ".", ms=2, label="measured")
    ax.plot(fit.simulation["t_s"], fit.simulation[f"{a}_deg"], label="fitted model")
    ax.set_ylabel(f"{a} (deg)")
axes[0].legend(fontsize=7); axes[-1].set_xlabel("camera time (s)");"""),
    ("md", "## 6. Error budget and report\nImage-acquisition error per angle, then the validation report."),
    ("code", """budget = estimate_error_budget(session, OUT, twin_duration_s=min(2.0, DURATION_S))  # a short twin keeps it quick
write_json_atomic(OUT / "error_budget.json", budget)
write_report(session, OUT, OUT / "report.html")
display(pd.DataFrame(budget.get("angles", {})).T)
report_path = OUT / "report.html"
report_path"""),
]


def build() -> nbformat.NotebookNode:
    """The notebook from CELLS: "md" markdown, "code" code, "code-parameters" a tagged code cell."""
    cells = []
    for kind, source in CELLS:
        if kind == "md":
            cells.append(new_markdown_cell(source))
        else:
            cell = new_code_cell(source)
            if kind == "code-parameters":
                cell.metadata["tags"] = ["parameters"]  # papermill's convention for the parameter cell
            cells.append(cell)
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"cell-{i:02d}"  # stable ids: regenerating gives the same file
    return nb


def main() -> int:
    nbformat.write(build(), NOTEBOOK)
    return 0


if __name__ == "__main__":
    sys.exit(main())
