"""Confidence intervals of the fitted fields: a linearised delete-one-block jackknife over the fitted residuals.

With the Jacobian J of the normalised residuals r at the solution (search coordinates φ,
``identify/fit.py``), the residuals are cut into blocks b of :data:`BLOCK_SAMPLES`
consecutive samples of one log. Leaving block b out moves the least-squares solution by,
to first order,

    δ_b = (JᵀJ − J_bᵀJ_b)⁻¹ J_bᵀ r_b,

and the covariance of φ is the jackknife's (G − 1)/G Σ_b (δ_b − δ̄)(δ_b − δ̄)ᵀ over the G
blocks (:func:`jackknife_covariance`). Why this and not the sandwich (JᵀJ)⁻¹ (Σ_b g_b g_bᵀ)
(JᵀJ)⁻¹ of the block scores g_b = J_bᵀ r_b: the replay's errors are correlated over time
(it starts and resynchronises from noisy measured states, ``identify/replay.py``, and leaves
structured errors at the noise floor), and a block that carries much of the information on
a field is also fitted closely by it, so its residuals understate what it contributes; the
jackknife refits without it. On 21 seeded draws of pneuservo's own plant the sandwich over
0.25 s blocks held the truth in 219 of 273 "95 %" intervals (80 %), this jackknife in 253
(93 %, :data:`MEASURED_COVERAGE`; docs/identify.md "Measured", re-measured on four of the
draws by ``tests/identify/test_recovery.py``).

95 % intervals are φ ± q σ(φ), with q the 97.5 % quantile of Student's t with G − 1 degrees
of freedom (:func:`interval_quantile`: 2.06 for the 26 blocks of two 6.5 s logs, → 1.96 for
long logs; the usual allowance for a covariance estimated from G blocks), mapped into each
field's unit inside its allowed range (:func:`field_interval`). They stay approximate: the
linearisation holds near the solution, and with a model that does not match the logs they
understate the uncertainty (the report says so).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BLOCK_SAMPLES", "Z95", "INTERVAL_METHOD", "MEASURED_COVERAGE", "residual_blocks", "jackknife_covariance",
           "interval_quantile", "fit_blocks", "phi_covariance", "field_interval"]

#: residuals are grouped into blocks of this many samples (0.5 s at 1 kHz) for the jackknife:
#: long enough to hold the replay's correlated errors, short enough that a 6 s log has a dozen
BLOCK_SAMPLES = 500
#: two-sided 95 % quantile of the normal distribution
Z95 = 1.959963984540054
#: how the intervals are made, for the report
INTERVAL_METHOD = (f"linearised delete-one-block jackknife over blocks of {BLOCK_SAMPLES} samples of the fitted residuals, "
                   "Student's t quantile (identify/intervals.py)")
#: (intervals that held the true value, intervals) on the seeded draws of pneuservo's own plant of
#: docs/identify.md, "Measured" (``tests/identify/test_recovery.py`` re-measures it on its draws)
MEASURED_COVERAGE = (253, 273)


def residual_blocks(fit_index: list[np.ndarray], samples: list[int], block: int = BLOCK_SAMPLES) -> np.ndarray:
    """Block number of every fitted residual: consecutive stretches of ``block`` samples of one log.

    ``fit_index``: per log, the flat indices (sample · 3 + signal) of its fitted residuals;
    ``samples``: per log, its number of samples. Blocks never span two logs.
    """
    out, offset = [], 0
    for idx, n in zip(fit_index, samples):
        out.append(offset + np.asarray(idx) // 3 // block)
        offset += n // block + 1
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def jackknife_covariance(jacobian: np.ndarray, residuals: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """Covariance of the search coordinates from a linearised delete-one-block jackknife.

    Parameters
    ----------
    jacobian : ndarray, shape (n, p)
        d residual / d φ at the solution (normalised residuals per search coordinate).
    residuals : ndarray, shape (n,)
        The residuals at the solution.
    blocks : ndarray of int, shape (n,)
        Block of each residual (:func:`residual_blocks`).

    Returns
    -------
    ndarray, shape (p, p)
        (G − 1)/G Σ_b (δ_b − δ̄)(δ_b − δ̄)ᵀ with δ_b = (JᵀJ − J_bᵀJ_b)⁺ J_bᵀ r_b, the first-order
        move of the solution when block b is left out, over the G blocks (squared φ units).
        A direction the Jacobian does not see at all has infinite variance in every field it
        involves; with no more blocks than fields seen (G − 1 of them span at most G − 1
        directions) every variance is infinite.
    """
    p = jacobian.shape[1]
    norms = np.linalg.norm(jacobian, axis=0)
    scaled = jacobian / np.where(norms > 0, norms, 1.0)  # columns of unit length: a conditioned JᵀJ
    _, sv, vt = np.linalg.svd(scaled, full_matrices=False)
    null = sv < sv[0] * 1e-10 if sv.size else np.ones(0, dtype=bool)  # directions the data do not see
    kept = vt[~null]
    z = scaled @ kept.T  # the residuals' Jacobian in the directions the data see
    _, which = np.unique(blocks, return_inverse=True)
    g = int(which.max()) + 1 if which.size else 0
    if g <= kept.shape[0]:  # too few blocks: the spread of the δ_b would miss some directions entirely
        return np.full((p, p), np.inf)
    gram = z.T @ z
    deltas = np.empty((g, kept.shape[0]))
    for b in range(g):
        rows = which == b
        zb = z[rows]
        deltas[b] = np.linalg.pinv(gram - zb.T @ zb, rcond=1e-12, hermitian=True) @ (zb.T @ residuals[rows])
    centred = deltas - deltas.mean(axis=0)
    cov_kept = (g - 1) / g * (centred.T @ centred)
    cov = kept.T @ cov_kept @ kept / np.outer(np.where(norms > 0, norms, 1.0), np.where(norms > 0, norms, 1.0))
    for k in np.flatnonzero(null):
        for j in np.flatnonzero(np.abs(vt[k]) > 1e-6):
            cov[j, j] = np.inf
    return cov


def interval_quantile(n_blocks: int) -> float:
    """The multiple of σ(φ) a 95 % interval spans either side: Student's t 97.5 % quantile with ``n_blocks`` − 1
    degrees of freedom (:data:`Z95` in the limit; infinite below two blocks)."""
    from scipy.stats import t as student

    if n_blocks < 2:
        return float("inf")
    return float(student.ppf(0.975, n_blocks - 1))


def fit_blocks(ident) -> np.ndarray:
    """:func:`residual_blocks` of an :class:`~pneuservo.identify.fit.Identification`'s fitted residuals."""
    pb = ident.problem
    return residual_blocks(pb.fit_index, [log.n for log in pb.logs])


def phi_covariance(ident) -> np.ndarray:
    """Covariance of every field's search coordinate φ of an :class:`~pneuservo.identify.fit.Identification`,
    shape (n, n): :func:`jackknife_covariance` for the fields the logs moved, NaN in the rows and columns of
    those they did not, an infinite variance for a field in a direction the Jacobian does not see."""
    active = np.flatnonzero(ident.active)
    n = len(ident.fields)
    cov = np.full((n, n), np.nan)
    if active.size:
        cov[np.ix_(active, active)] = jackknife_covariance(ident.jacobian[:, active], ident.residuals, fit_blocks(ident))
    return cov


def field_interval(f, phi: float, sd_phi: float, quantile: float = Z95) -> tuple[float, float, str, list[str]]:
    """Approximate 95 % interval of field ``f`` at coordinate ``phi`` with standard deviation ``sd_phi`` of φ,
    inside the field's allowed range: ``(low, high, how, truncated ends)``. With q = ``quantile``
    (:func:`interval_quantile`; 1.96 by default):

    * a field searched in log space: value·e^(±q σφ) (``how = "log"``);
    * a linear field whose range starts at 0 and whose value is positive (overlaps, leakage,
      friction): on log(value) by the delta method, σ_log = σ_value / value, so
      value·e^(±q σ_log) (``"log (delta method)"``);
    * any other: value ± q σ_value (``"linear"``).

    An end beyond the allowed range is put at the range's end and named in ``truncated``
    (``"low"``, ``"high"``).
    """
    value = f.value(phi)
    lo_allowed, hi_allowed = f.allowed
    with np.errstate(over="ignore"):
        if f.log:
            low, high = value * float(np.exp(-quantile * sd_phi)), value * float(np.exp(quantile * sd_phi))
            how = "log"
        elif lo_allowed == 0.0 and value > 0.0:
            sd_log = f.scale * sd_phi / value
            low, high = value * float(np.exp(-quantile * sd_log)), value * float(np.exp(quantile * sd_log))
            how = "log (delta method)"
        else:
            low, high = value - quantile * f.scale * sd_phi, value + quantile * f.scale * sd_phi
            how = "linear"
    truncated = []
    if low < lo_allowed:
        low = lo_allowed
        truncated.append("low")
    if high > hi_allowed:
        high = hi_allowed
        truncated.append("high")
    return low, high, how, truncated
