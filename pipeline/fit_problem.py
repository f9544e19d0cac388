"""The fit's least-squares problem: weighted residuals of the free parameters, and their Jacobian.

pipeline/fit.py solves it; docs/fit.md has the model (simulation + measurement offsets and lags).
"""

from __future__ import annotations

import logging

import numpy as np

from pipeline.errors import StageError
from pipeline.fit_data import FitData
from pipeline.fit_params import Parameter, apply_values
from pipeline.model import simulate

log = logging.getLogger(__name__)

FD_REL = 3e-3  # forward-difference step, relative to max(|x|, typical size)
SIM_TOL = 1e-8  # rtol = atol of the simulations inside the fit
TYPICAL = (("rig.damping.", 0.1), ("antiswing.k_l", 0.1), ("antiswing.pretension_n", 1.0), ("simulation.", 1.0),
           ("fit.time_offset_s", 0.01))


class Problem:
    """Weighted residuals (M,) of the free parameters x (session units), with a parallel Jacobian.

    x = (model parameters of ``table`` that are free, then one measurement offset (deg) per
    angle of ``offset_prior_deg`` > 0, then one measurement lag (s) per angle of ``lag_prior_s``
    > 0). The offsets are the reconstruction's constant calibration error, the lags an
    inter-frame codec's picture lag: the measured angle is modelled as simulation(t - lag) +
    offset ~ simulation - lag * d(simulation)/dt + offset, each term with a Gaussian prior
    N(0, prior^2) as an extra residual row.
    """

    def __init__(self, params, table: list[Parameter], motion, data: FitData, motion_clock, pool,
                 offset_prior_deg: np.ndarray | None = None, lag_prior_s: np.ndarray | None = None):
        self.params, self.table, self.motion, self.data, self.pool = params, table, motion, data, pool
        self.clock = motion_clock  # (offset_s, drift_ppm) of a log motion, None otherwise
        self.free = [p for p in table if p.free]
        self.mask = np.isfinite(data.y) & (data.w > 0)
        prior = np.zeros(4) if offset_prior_deg is None else np.asarray(offset_prior_deg, float)
        self.prior_deg = prior  # (4,)
        self.offset_angles = np.nonzero(prior > 0)[0]  # (k,)
        self.offset_prior = prior[self.offset_angles]
        self.lag_prior_all = np.zeros(4) if lag_prior_s is None else np.asarray(lag_prior_s, float)  # (4,)
        self.lag_angles = np.nonzero(self.lag_prior_all > 0)[0]  # (l,)
        self.lag_prior = self.lag_prior_all[self.lag_angles]
        self.x_scale = np.r_[[max(abs(p.value), _typical(p)) for p in self.free], self.offset_prior, self.lag_prior]
        self.steps = FD_REL * self.x_scale[:len(self.free)]
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # x, residuals, simulation
        self.n_simulations = 0  # counted on the calling thread only

    @property
    def x0(self) -> np.ndarray:
        return np.r_[[p.value for p in self.free], np.zeros(self.n_terms)]

    @property
    def n_terms(self) -> int:
        """Measurement terms after the free parameters in x: offsets, then lags."""
        return self.offset_angles.size + self.lag_angles.size

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        k = self.n_terms
        return (np.r_[[p.lower for p in self.free], np.full(k, -np.inf)],
                np.r_[[p.upper for p in self.free], np.full(k, np.inf)])

    def offsets(self, x: np.ndarray) -> np.ndarray:
        """The measurement offsets (4,) deg in x (0 for angles without one)."""
        out = np.zeros(4)
        n = len(self.free)
        out[self.offset_angles] = x[n:n + self.offset_angles.size]
        return out

    def lags(self, x: np.ndarray) -> np.ndarray:
        """The measurement lags (4,) s in x (0 for angles without one)."""
        out = np.zeros(4)
        out[self.lag_angles] = x[len(self.free) + self.offset_angles.size:]
        return out

    def _rate(self, sim: np.ndarray) -> np.ndarray:
        """d(sim)/dt (N, 4) deg/s on the data's times (0 where the simulation failed)."""
        return np.nan_to_num(np.gradient(sim, self.data.t, axis=0)) if len(self.data.t) > 1 else np.zeros_like(sim)

    def _measured(self, sim: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The prediction of the measured angles (N, 4) deg from the simulated ones: lags and offsets added."""
        if self.lag_angles.size:
            sim = sim - self.lags(x) * self._rate(sim)
        return sim + self.offsets(x)

    def simulate(self, x: np.ndarray) -> np.ndarray:
        """Simulated angles (N, 4) deg; NaN where the integration failed."""
        model, q0, qd0, dt = apply_values(self.params, self.table, {p.name: v for p, v in zip(self.free, x)})
        motion = self.motion if self.clock is None else self.motion.retimed(self.clock[0] + dt, self.clock[1])
        try:
            return np.degrees(simulate(model, motion, q0, qd0, self.data.t, rtol=SIM_TOL, atol=SIM_TOL,
                                       with_forces=False).q)
        except StageError as exc:  # a wild trial point: score it badly rather than stop the fit
            log.debug("fit: trial simulation failed (%s)", exc)
            return np.full(self.data.y.shape, np.nan)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The fitted prediction of the measured angles (N, 4) deg: simulation with the measurement terms."""
        return self._measured(self.simulate(x), x)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        if self._cache is not None and np.array_equal(self._cache[0], x):
            return self._cache[1]
        sim = self.simulate(x)
        r = self._weighted(sim, x)
        self.n_simulations += 1
        self._cache = (x.copy(), r, sim)
        return r

    def _weighted(self, sim: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Data rows in time order (angles interleaved), then the measurement terms' prior rows."""
        r = ((self._measured(sim, x) - self.data.y) * self.data.w)[self.mask]
        return np.r_[np.nan_to_num(r, nan=1e3), x[len(self.free):] / np.r_[self.offset_prior, self.lag_prior]]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(M, n_free): forward differences for the model (stepping inward at an upper bound), exact for the
        measurement terms (a lag's column at the unperturbed simulation's rate)."""
        f0 = self.residuals(x)
        n = len(self.free)
        steps = np.array([-h if xi + h > p.upper else h for xi, h, p in zip(x, self.steps, self.free)])
        trials = [x + np.eye(x.size)[i] * steps[i] for i in range(n)]
        cols = list(self.pool.map(lambda xt: self._weighted(self.simulate(xt), xt), trials))
        self.n_simulations += len(trials)
        model = [(c - f0) / h for c, h in zip(cols, steps)]
        m = int(self.mask.sum())
        rate = self._rate(self._cache[2]) if self.lag_angles.size else None  # residuals(x) above cached it
        terms = [(i, prior, np.ones_like(self.data.y)) for i, prior in zip(self.offset_angles, self.offset_prior)]
        terms += [(i, prior, -rate) for i, prior in zip(self.lag_angles, self.lag_prior)]
        cols = []
        for j, (i, prior, d_measured) in enumerate(terms):  # d_measured (N, 4): d(prediction)/d(term)
            col = np.zeros(f0.size)
            col[:m] = np.where(self.mask, self.data.w * d_measured * (np.arange(4) == i), 0.0)[self.mask]
            col[m + j] = 1.0 / prior
            cols.append(col)
        return np.stack(model + cols, axis=1)

    @property
    def series(self) -> np.ndarray:
        """The angle (0-3) of each residual row; the prior rows are series 4, 5, ..."""
        return np.r_[np.nonzero(self.mask)[1], 4 + np.arange(self.n_terms)]


def _typical(p: Parameter) -> float:
    if p.name.startswith("rig.") and p.name.endswith("_cable_m"):
        return p.value
    return next(size for prefix, size in TYPICAL if p.name.startswith(prefix))
