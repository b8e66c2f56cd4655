"""The fit's problem: the logs, the fitted fields, the held-back blocks, and the replayed cost of a candidate.

:class:`FitSettings` says how the fit searches; :class:`FitProblem` replays candidate rigs
(``identify/replay.py``) and turns their readings into normalised residuals, costs, the noise
floor and forward-difference Jacobians; :func:`~pneuservo.identify.fit.identify` searches over it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import ParameterError, spec, validate
from ..plant.rig_params import RigParams
from .fields import DEAD_VOLUME_FIELDS, FitField, apply_values, with_transport_delay
from .logs import MeasuredLog
from .replay import LogReplay

__all__ = ["FitSettings", "FitProblem", "holdout_every", "local_fit", "PENALTY"]

#: residual of every sample of a replay that diverged or of a candidate that is not a valid
#: rig (a normalised residual; a replay that stays finite is below ≈ 1)
PENALTY = 3.0


# floors of the normalising range: a log whose pressure hardly changes is not weighted up without bound
_MIN_RANGE = (1.0e-3, 1.0e4, 1.0e4)


@dataclass(frozen=True)
class FitSettings:
    """How the fit searches (the defaults fit 60 s of logs in under a minute on this 2-core machine, docs/identify.md).

    Attributes
    ----------
    holdout : float
        Fraction of every log held back from the fit (0: none).
    holdout_block : float
        Length of the blocks the held-back data is made of, s.
    starts : int
        Sobol first guesses besides the starting rig.
    refine : int
        Best first guesses improved by a short local fit before the final one.
    refine_evaluations : int
        Function evaluations of each short local fit.
    max_evaluations : int
        Function evaluations of the final local fit.
    extended_evaluations : int
        Function evaluations of the extended structure's fit (from the basic solution, no
        first-guess draws, at most one restart).
    restarts : int
        Fresh local fits started from the final one while its cost stays above 2.5 times the
        noise floor and each lowers it by at least 1 %.
    workers : int
        Threads replaying the candidates of one evaluation at once (0: one per CPU); the fit
        does not depend on it.
    seed : int
        Seed of the Sobol scrambling.
    step : float
        Forward-difference step of the Jacobian, in search coordinates (relative change in
        log space; field scales for linear fields).
    ftol, xtol : float
        Stopping tolerances of ``least_squares`` (relative cost change, relative step).
        At the noise floor a step changes the cost by far less than 1e-6; the defaults
        stop there instead of spending evaluations on digits the noise does not carry.
    """

    holdout: float = spec(0.25, "-", 0.0, 0.5, "fraction of every log held back from the fit")
    holdout_block: float = spec(2.0, "s", 0.05, 1000.0, "length of the held-back blocks")
    starts: int = spec(16, "-", 0, 4096, "multi-start first guesses besides the starting rig")
    refine: int = spec(3, "-", 1, 64, "first guesses refined by a short local fit")
    refine_evaluations: int = spec(6, "-", 1, 1000, "function evaluations of each short local fit")
    max_evaluations: int = spec(60, "-", 1, 10000, "function evaluations of the final local fit")
    extended_evaluations: int = spec(30, "-", 1, 10000, "function evaluations of the extended structure's fit")
    restarts: int = spec(3, "-", 0, 100, "fresh local fits from the final one while it stays above the noise floor")
    workers: int = spec(0, "-", 0, 1024, "threads replaying candidates at once (0: one per CPU)")
    seed: int = spec(0, "-", 0, 2**32 - 1, "seed of the Sobol scrambling")
    step: float = spec(1e-3, "-", 1e-8, 0.1, "forward-difference step of the Jacobian (search coordinates)")
    ftol: float = spec(1e-6, "-", 1e-15, 0.1, "stop when a step lowers the cost by less than this fraction")
    xtol: float = spec(1e-5, "-", 1e-15, 0.1, "stop when a step moves the search coordinates by less than this (relative)")

    def __post_init__(self) -> None:
        validate(self)


def holdout_every(settings: FitSettings) -> int:
    """Every how many blocks one is held back (``holdout`` rounded to a whole period of blocks)."""
    return max(int(round(1.0 / settings.holdout)), 2)


def _holdout_mask(log: MeasuredLog, settings: FitSettings) -> np.ndarray:
    """True at the samples held back from the fit."""
    if settings.holdout <= 0.0:
        return np.zeros(log.n, dtype=bool)
    every = holdout_every(settings)
    block = np.floor((log.t - log.t[0]) / settings.holdout_block).astype(np.int64)
    return block % every == every - 1


class FitProblem:
    """The logs, the fields and the residuals of a candidate.

    Parameters
    ----------
    logs : list of MeasuredLog
        The measurements.
    start : RigParams
        The starting rig (its unfitted fields are taken as known).
    fields : list of FitField
        What is fitted.
    settings : FitSettings
        Held-back data (the rest is used by :func:`identify`).
    delay : int, optional
        The lines' transport delay of every candidate, whole control periods: each candidate
        rig gets lines of that delay (:func:`~pneuservo.identify.fields.with_transport_delay`,
        with a volume of their own only when no dead volume is fitted). Default: the start's lines.
    """

    def __init__(self, logs: list[MeasuredLog], start: RigParams, fields: list[FitField], settings: FitSettings,
                 delay: int | None = None):
        self.delay = delay
        # the dead volumes fitted: they hold the lines' volume, the lines need none of their own
        self.add_line_volume = not any(f.name in DEAD_VOLUME_FIELDS for f in fields)
        self.logs = logs
        self.start = start
        self.fields = fields
        self.settings = settings
        self.replays = [LogReplay(log, start) for log in logs]
        self.measured = [log.measured() for log in logs]
        self.scales = []
        self.fit_index = []
        self.held_index = []
        for log, meas, rep in zip(logs, self.measured, self.replays):
            span = np.nanmax(meas, axis=0) - np.nanmin(meas, axis=0)
            self.scales.append(np.maximum(span, _MIN_RANGE))
            use = np.isfinite(meas) & ~rep.excluded()[:, None]
            if log.blocked:
                use[:, 0] = False  # a clamped rod's position says nothing
            held = _holdout_mask(log, settings)[:, None] & use
            self.fit_index.append(np.flatnonzero((use & ~held).ravel()))
            self.held_index.append(np.flatnonzero(held.ravel()))
        self.n_residuals = int(sum(len(i) for i in self.fit_index))
        self.n_held = int(sum(len(i) for i in self.held_index))
        self.lane_runs = 0
        self.simulated_seconds = 0.0

    def noise_floor(self) -> float:
        """The cost the sensors' noise alone leaves: ½ Σ (σ/range)² over the fitted values, with each
        signal's noise σ estimated from its third differences (white noise: var(Δ³e) = 20 σ²; the
        measured motion, smooth at 1 kHz behind the anti-alias filter, hardly enters them), and at
        least the ADC's quantisation, LSB²/12 (a reading that holds still has constant differences).
        A model that matches leaves about twice this: the synchronisations start from noisy
        measurements."""
        sensors = self.start.sensors
        quantisation = np.array([sensors.position_lsb, sensors.pressure_lsb, sensors.pressure_lsb]) ** 2 / 12.0
        total = 0.0
        for i, meas in enumerate(self.measured):
            idx = self.fit_index[i]
            for s in range(3):
                count = np.count_nonzero(idx % 3 == s)
                if count == 0:
                    continue
                d3 = np.diff(meas[:, s], 3)
                d3 = np.sort(np.abs(d3[np.isfinite(d3)]))
                # the smallest 95 % leave out steps and impacts; a normal distribution cut at its 95 %
                # quantile keeps 0.79 of its variance (a MAD would see the ADC's steps as zeros)
                kept = d3[: int(0.95 * d3.size)]
                var = float(np.mean(kept**2)) / 0.79 / 20.0 if kept.size else 0.0
                total += 0.5 * count * max(var, quantisation[s]) / self.scales[i][s] ** 2
        return float(total)

    def rig_at(self, phi: np.ndarray) -> RigParams | None:
        """The rig at search coordinates ``phi``, or None if the values make no valid rig."""
        values = [f.value(p) for f, p in zip(self.fields, phi)]
        try:
            rig = apply_values(self.start, self.fields, values)
            if self.delay is not None:
                rig = with_transport_delay(rig, self.delay, add_volume=self.add_line_volume)
            return rig
        except ParameterError:
            return None

    def readings(self, phis: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """Replayed readings of every candidate: per log an array (len(phis), n, 3), and which candidates are valid rigs."""
        rigs = [self.rig_at(phi) for phi in phis]
        valid = np.array([r is not None for r in rigs])
        usable = [r if r is not None else self.start for r in rigs]
        out = []
        for rep in self.replays:
            out.append(rep.run([rep.rig_for(r) for r in usable], workers=self.settings.workers or None))
            self.lane_runs += len(usable)
            self.simulated_seconds += len(usable) * rep.log.duration
        return out, valid

    def normalised(self, i: int, readings: np.ndarray) -> np.ndarray:
        """(readings − measured) / range of log ``i``, shape (..., n, 3)."""
        return (readings - self.measured[i]) / self.scales[i]

    def residual_vectors(self, phis: list[np.ndarray], which: str = "fit") -> np.ndarray:
        """Residual vector of every candidate, shape (len(phis), n_residuals): the fitted (or held-back) samples of all logs."""
        readings, valid = self.readings(phis)
        parts = []
        for i, r in enumerate(readings):
            idx = self.fit_index[i] if which == "fit" else self.held_index[i]
            flat = self.normalised(i, r).reshape(len(phis), -1)[:, idx]
            bad = ~np.all(np.isfinite(flat), axis=1) | ~valid
            flat[bad] = PENALTY
            parts.append(flat)
        return np.concatenate(parts, axis=1)

    def fit_and_held_costs(self, phi: np.ndarray) -> tuple[float, float]:
        """½ Σ r² over the fitted and over the held-back samples at ``phi`` (one replay; NaN: nothing held back)."""
        readings, valid = self.readings([phi])
        fit = held = 0.0
        for i, r in enumerate(readings):
            flat = self.normalised(i, r).ravel()
            for idx, which in ((self.fit_index[i], "fit"), (self.held_index[i], "held")):
                part = flat[idx]
                if not (valid[0] and np.all(np.isfinite(part))):
                    part = np.full(part.shape, PENALTY)
                if which == "fit":
                    fit += 0.5 * float(part @ part)
                else:
                    held += 0.5 * float(part @ part)
        return fit, held if self.n_held else math.nan

    def cost(self, phis: list[np.ndarray]) -> np.ndarray:
        """½ Σ r² of every candidate (the least-squares cost)."""
        r = self.residual_vectors(phis)
        return 0.5 * np.einsum("ij,ij->i", r, r)

    def jacobian(self, phi: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals at ``phi`` and their forward-difference Jacobian over the ``active`` fields (one batch)."""
        step = self.settings.step
        lanes = [phi.copy()]
        steps = []
        for j in np.flatnonzero(active):
            lo, hi = self.fields[j].bounds
            h = step if phi[j] + step <= hi else -step  # step away from a bound
            q = phi.copy()
            q[j] += h
            lanes.append(q)
            steps.append(h)
        r = self.residual_vectors(lanes)
        jac = (r[1:] - r[0]).T / np.asarray(steps)
        return r[0], jac


def local_fit(pb: FitProblem, start: np.ndarray, active: np.ndarray, evaluations: int, settings: FitSettings):
    """``least_squares`` (trust-region reflective, bounds = the fields' ranges) of the ``active`` fields of
    ``pb`` from ``start``, at most ``evaluations`` evaluations. Returns ``(phi, cost, result)``."""
    from scipy.optimize import least_squares

    lb = np.array([f.bounds[0] for f in pb.fields])
    ub = np.array([f.bounds[1] for f in pb.fields])
    idx = np.flatnonzero(active)

    def expand(p):
        q = start.copy()
        q[idx] = p
        return q

    res = least_squares(lambda p: pb.residual_vectors([expand(p)])[0], np.clip(start[idx], lb[idx], ub[idx]),
                        jac=lambda p: pb.jacobian(expand(p), active)[1], bounds=(lb[idx], ub[idx]),
                        method="trf", x_scale="jac", max_nfev=evaluations, ftol=settings.ftol,
                        xtol=settings.xtol, gtol=1e-10)
    return expand(res.x), float(res.cost), res
