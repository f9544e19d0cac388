"""benchmarks/diag_codec_error.py on a fabricated pair: the codec's pixel error and its angle ratio come out."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.session import ANGLES

ROOT = Path(__file__).resolve().parents[1]


def _seed_dir(folder: Path, uv: np.ndarray, angles: np.ndarray, picture: list[str] | None) -> Path:
    """A bench_honesty seed folder with one track (cam0/hook) and the four angles (std_filter 0.01 deg)."""
    (folder / "results").mkdir(parents=True)
    n = len(uv)
    tracks = pd.DataFrame({"frame": np.arange(n), "t_s": 0.03 * np.arange(n), "camera": "cam0", "marker": "hook",
                           "u_px": uv[:, 0], "v_px": uv[:, 1], "quality": 1.0, "status": "ok"})
    if picture:
        tracks["picture"] = picture
    tracks.to_csv(folder / "results" / "tracks.csv", index=False)
    table = {"t_s": 0.03 * np.arange(n)}
    for i, a in enumerate(ANGLES):
        table[f"{a}_deg"], table[f"{a}_std_filter_deg"] = angles[:, i], np.full(n, 0.01)
    pd.DataFrame(table).to_csv(folder / "results" / "angles.csv", index=False)
    return folder


def test_the_pair_gives_the_codec_error_and_its_ratio_to_the_smoother_std(tmp_path):
    rng = np.random.default_rng(0)
    n = 2000
    uv, angles = rng.normal(300.0, 20.0, (n, 2)), rng.normal(0.0, 5.0, (n, 4))
    codec = np.zeros((n, 2))
    kicks = rng.normal(0.0, 0.1 * np.sqrt(1 - 0.5**2), (n, 2))
    for k in range(1, n):  # AR(1), lag-1 correlation 0.5, 0.1 px
        codec[k] = 0.5 * codec[k - 1] + kicks[k]
    png = _seed_dir(tmp_path / "png", uv, angles, None)
    video = _seed_dir(tmp_path / "mp4", uv + codec, angles + rng.normal(0.0, 0.02, (n, 4)),
                      ["I" if k % 12 == 0 else "P" for k in range(n)])
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "diag_codec_error.py"), str(video), str(png)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    line = next(s for s in done.stdout.splitlines() if "cam0 hook u" in s)
    rms, lag1 = float(line.split("rms ")[1].split(" px")[0]), float(line.split("autocorrelation ")[1].split(" /")[0])
    assert abs(rms - 0.1) < 0.015 and abs(lag1 - 0.5) < 0.08, line
    ratio = float(done.stdout.splitlines()[-1].split("rms ")[1])
    assert abs(ratio - 2.0) < 0.1, done.stdout  # 0.02 deg against the smoother's 0.01
