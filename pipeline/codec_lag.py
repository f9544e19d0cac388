"""Picture-type lag of inter-frame video: its predicted pictures show a moving marker late.

An inter-frame codec (mp4v, H.264, ...) codes a predicted picture (P, B) as blocks of earlier
pictures moved by motion vectors plus a coarsely quantised residual, so the decoded marker
keeps part of its earlier image and its tracked centre lags the motion; an intra picture (I)
is coded on its own and does not. On the sea5 sample (mp4v, one intra picture in 12) the
tracked centres of predicted pictures lag by 0.2-4.9 ms and those of intra pictures by at most
0.3 ms (against the truth, benchmarks/diag_track_lag.py), a different lag per camera, marker
and axis. A relative lag of hook and payload is a velocity-proportional error of theta2, which
the fit reads as damping (docs/fit.md: 0.085 instead of 0.05).

The state cannot absorb the difference between picture types (one state serves both), so it
can be measured from the data: after a first filter and smoother pass, each track's residuals
(measured minus predicted pixel) are regressed on the predicted pixel velocity, with one slope
per picture type and a constant, per camera, marker and axis. The lead of each predicted
picture type relative to the intra pictures, tau_type - tau_I, is then taken out of that
type's pixels (minus tau times the velocity, tau shrunk by its noise), which puts every
picture on the intra pictures' timing, and the filter runs again. What is left is the intra
pictures' own lag, common to a track's frames and within 0.3 ms on the sample.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

INTRA = "I"
MIN_PICTURES = 60  # rows of a picture type per track for a lag estimate: on mp4v (1 intra frame in 12) 24 s at 30 fps;
#                   with the 33 of 12 s records the estimates were too noisy to help (bench_honesty, sea5)
RESIDUAL_CUT = 5.0  # residuals beyond this many robust sigmas (gated markers, wrong blobs) are left out


@dataclass(frozen=True)
class PictureLag:
    """Lead (s) of one picture type relative to the intra pictures of one track, per axis (u, v)."""

    camera: int  # index into the reconstruction's cameras
    role: int  # index into ukf_model.ROLES
    picture: str  # "P", "B", ...
    lead_s: np.ndarray  # (2,): measured = true(t + lead) relative to the intra pictures
    std_s: np.ndarray  # (2,)
    n: int  # rows of this picture type

    @property
    def applied_s(self) -> np.ndarray:
        """(2,) the lead taken out: shrunk by max(0, 1 - std^2 / lead^2) (positive-part James-Stein),
        so a lead within its noise moves nothing and a clear one nearly all of it; unshrunk, the
        noise of the estimates on tracks without a lag made the angles 10 % worse."""
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.clip(1.0 - (self.std_s / self.lead_s) ** 2, 0.0, 1.0)
        return np.nan_to_num(shrink) * self.lead_s


def has_picture_types(rows: pd.DataFrame) -> bool:
    """True when the rows carry intra and predicted picture types (tracks.csv column ``picture``)."""
    return "picture" in rows.columns and mixes_intra_and_predicted(picture_types(rows))


def mixes_intra_and_predicted(pictures: np.ndarray) -> bool:
    """True when the picture types (R,) str hold intra and predicted pictures: inter-frame video."""
    kinds = set(pictures.tolist())
    return INTRA in kinds and bool(kinds - {INTRA, ""})


def picture_types(rows: pd.DataFrame) -> np.ndarray:
    """(R,) str: each row's picture type, "" where it has none (PNG frames; an empty csv cell)."""
    return np.array([p if isinstance(p, str) else "" for p in rows["picture"].to_numpy(object)], dtype=str)


def track_velocity(rows: pd.DataFrame, uv: np.ndarray) -> np.ndarray:
    """(R, 2) px/s: the time derivative of uv (R, 2) along each camera's and marker's rows."""
    vel = np.zeros_like(uv)
    for _, idx in rows.groupby(["cam", "role"]).indices.items():
        if len(idx) > 2:
            vel[idx] = np.gradient(uv[idx], rows["t_s"].to_numpy(float)[idx], axis=0)
    return vel


def picture_lags(rows: pd.DataFrame, predicted: np.ndarray, velocity: np.ndarray) -> list[PictureLag]:
    """Leads of the predicted picture types relative to the intra ones, per track (camera, role).

    rows: measurement rows (``cam``, ``role``, ``picture``, ``u_px``, ``v_px``), R of them;
    predicted (R, 2) px: the smoothed state's pixels; velocity (R, 2) px/s: their time derivative.
    """
    residual = rows[["u_px", "v_px"]].to_numpy(float) - predicted
    picture = picture_types(rows)
    lags = []
    for (cam, role), idx in rows.groupby(["cam", "role"]).indices.items():
        types = [p for p in sorted(set(picture[idx]) - {INTRA, ""}) if np.sum(picture[idx] == p) >= MIN_PICTURES]
        if np.sum(picture[idx] == INTRA) < MIN_PICTURES or not types:
            continue
        fits = [_slopes(residual[idx, axis], velocity[idx, axis], picture[idx], types) for axis in (0, 1)]
        for j, p in enumerate(types):
            lead = np.array([f[0][j] for f in fits])
            std = np.array([f[1][j] for f in fits])
            lags.append(PictureLag(int(cam), int(role), p, lead, std, int(np.sum(picture[idx] == p))))
    return lags


def lags_to_take_out(rows: pd.DataFrame, predicted: np.ndarray) -> tuple[list[PictureLag], np.ndarray]:
    """The picture lags of :func:`picture_lags` that move something once shrunk by their noise,
    and the velocity (R, 2) px/s of the predicted pixels (R, 2) they were measured with."""
    velocity = track_velocity(rows, predicted)
    lags = [lag for lag in picture_lags(rows, predicted, velocity) if np.any(lag.applied_s != 0.0)]
    return lags, velocity


def _slopes(r: np.ndarray, v: np.ndarray, picture: np.ndarray, types: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Least squares r = b + tau_I v [I] + sum tau_p v [p]: (tau_p - tau_I, its std) per type p."""
    cols = [np.ones_like(v), v * (picture == INTRA)] + [v * (picture == p) for p in types]
    X = np.column_stack(cols)
    used = np.isin(picture, [INTRA, *types])
    mad = np.median(np.abs(r[used] - np.median(r[used])))
    used &= np.abs(r - np.median(r[used])) <= RESIDUAL_CUT * 1.4826 * max(mad, 1e-9)
    beta, *_ = np.linalg.lstsq(X[used], r[used], rcond=None)
    dof = max(int(used.sum()) - X.shape[1], 1)
    cov = np.linalg.pinv(X[used].T @ X[used]) * float(np.sum((r[used] - X[used] @ beta) ** 2)) / dof
    lead = beta[2:] - beta[1]
    std = np.sqrt([cov[2 + j, 2 + j] + cov[1, 1] - 2 * cov[1, 2 + j] for j in range(len(types))])
    return lead, std


def on_intra_timing(rows: pd.DataFrame, velocity: np.ndarray, lags: list[PictureLag]) -> pd.DataFrame:
    """A copy of rows whose predicted pictures' pixels are moved by -lead * velocity."""
    out = rows.copy()
    uv = out[["u_px", "v_px"]].to_numpy(float, copy=True)
    picture = picture_types(out)
    for lag in lags:
        sel = (out["cam"].to_numpy() == lag.camera) & (out["role"].to_numpy() == lag.role) & (picture == lag.picture)
        uv[sel] -= lag.applied_s * velocity[sel]
    out[["u_px", "v_px"]] = uv
    return out
