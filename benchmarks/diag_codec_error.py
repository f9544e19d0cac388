"""The codec's own error, measured on pairs of runs of the same renders: one as inter-frame video, one as PNG.

    python benchmarks/diag_codec_error.py VIDEO_SEED_DIR PNG_SEED_DIR [VIDEO_SEED_DIR PNG_SEED_DIR ...]

Each directory is a seed folder of benchmarks/bench_honesty.py (session/ and results/ with tracks.csv
and angles.csv); the two of a pair come from the same scenario and seed, rendered once with an
inter-frame codec and once as PNG frames (the scenario's camera format), so their tracks differ by
the codec alone. Per track axis: the rms of that difference (px), its lag-1..3 autocorrelations, and
its rms on intra (I) and predicted (P) pictures. Per angle: the codec's part of the angle error (the
video run's angles minus the PNG run's) over the video run's smoother std (``*_std_filter_deg``);
the rms of those ratios over all pairs and angles is what reconstruct.CODEC_ERROR_OVER_FILTER_STD
holds (docs/reconstruction.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.session import ANGLES  # noqa: E402


def autocorrelation(x: np.ndarray, lags: range) -> list[float]:
    """Sample autocorrelations of x (n,) at the given lags, about its mean."""
    x = x - x.mean()
    return [float(np.sum(x[:-k] * x[k:]) / np.sum(x * x)) for k in lags]


def track_errors(video: Path, png: Path) -> list[str]:
    """One line per camera, marker and axis: the codec's pixel error between the pair's tracks."""
    a, b = (pd.read_csv(d / "results" / "tracks.csv") for d in (video, png))
    m = a.merge(b, on=["frame", "camera", "marker"], suffixes=("", "_png"))
    m = m[(m["status"] == "ok") & (m["status_png"] == "ok")].sort_values("frame")
    lines = []
    for (cam, marker), g in m.groupby(["camera", "marker"]):
        for axis in ("u", "v"):
            d = (g[f"{axis}_px"] - g[f"{axis}_px_png"]).to_numpy(float)
            by_picture = {p: np.sqrt(np.mean((d[g["picture"] == p] - d.mean()) ** 2))
                          for p in ("I", "P") if "picture" in g and (g["picture"] == p).any()}
            lines.append(f"  {cam} {marker} {axis}: rms {np.std(d):.3f} px, lag-1..3 autocorrelation "
                         f"{' / '.join(f'{r:.2f}' for r in autocorrelation(d, range(1, 4)))}, "
                         + ", ".join(f"{p} pictures {v:.3f} px" for p, v in by_picture.items()))
    return lines


def angle_ratios(video: Path, png: Path) -> dict[str, float]:
    """Per angle: rms(video angles - PNG angles) / rms(the video run's smoother std)."""
    a, b = (pd.read_csv(d / "results" / "angles.csv") for d in (video, png))
    m = a.merge(b, on="t_s", suffixes=("", "_png"))
    out = {}
    for angle in ANGLES:
        d = (m[f"{angle}_deg"] - m[f"{angle}_deg_png"]).to_numpy(float)
        std = m[f"{angle}_std_filter_deg"].to_numpy(float)
        ok = np.isfinite(d) & np.isfinite(std)
        if ok.any():
            out[angle] = float(np.sqrt(np.mean(d[ok] ** 2) / np.mean(std[ok] ** 2)))
    return out


def main(argv: list[str]) -> None:
    if len(argv) < 2 or len(argv) % 2:
        sys.exit("usage: diag_codec_error.py VIDEO_SEED_DIR PNG_SEED_DIR [...] (pairs)")
    ratios = []
    for video, png in zip(map(Path, argv[::2]), map(Path, argv[1::2])):
        print(f"{video} against {png}:")
        print("\n".join(track_errors(video, png)))
        r = angle_ratios(video, png)
        ratios += list(r.values())
        print("  codec angle error / smoother std: " + ", ".join(f"{a} {v:.2f}" for a, v in r.items()))
    ratios = np.array(ratios)
    print(f"all {len(ratios)} pair-angles: ratio {ratios.min():.2f}-{ratios.max():.2f}, "
          f"rms {np.sqrt(np.mean(ratios**2)):.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
