"""The lines' transport delay of the extended model structure: a grid of whole control periods, then short refits.

The loops delay the valves' commands by whole control periods (docs/plant.md, "Lines and
supply droop"), so the replay's cost is piecewise constant in the delay, with no gradient for
the optimiser; :func:`delay_search` replays a solution with 0, 1, 2 … periods and refits the
best and its neighbours briefly (docs/identify.md, "Transport delay"). Used by
:func:`~pneuservo.identify.fit.identify` for the extended structure.
"""

from __future__ import annotations

import math

import numpy as np

from .problem import FitProblem, FitSettings, local_fit

__all__ = ["delay_search", "DELAY_SEARCH_SPAN", "DELAY_SEARCH_PATIENCE"]

#: the transport delays the extended structure tries: 0 … this, s (whole control periods)
DELAY_SEARCH_SPAN = 0.010
#: ... stopping once the held-back cost has not fallen for this many delays in a row
DELAY_SEARCH_PATIENCE = 3


def delay_search(pb: FitProblem, phi: np.ndarray, active: np.ndarray | None = None,
                 settings: FitSettings | None = None) -> tuple[int, list[dict], np.ndarray]:
    """The lines' transport delay, whole control periods, that replays ``pb``'s logs best from ``phi``.

    Tries 0, 1, 2 … periods up to :data:`DELAY_SEARCH_SPAN` (at most
    :data:`~pneuservo.plant.lines.MAX_LINE_DELAY_PERIODS`) at ``phi``, stopping once the
    criterion has not fallen for :data:`DELAY_SEARCH_PATIENCE` delays in a row; the criterion is
    the held-back cost (the fitted cost when nothing is held back). With ``settings``, the best
    delay and its two neighbours are then each given a short local fit of the ``active`` fields
    (``refine_evaluations``: at ``phi`` the fields have partly made up for a wrong delay, which
    favours a delay near the one they were fitted with), and the search walks on to a neighbour
    while one refits better (each refit from its neighbour's); the best refit is kept.

    Returns the best delay, per delay tried ``{"periods", "delay" (s), "cost",
    "held_back_cost"}`` (and ``"refitted_cost"``, ``"refitted_held_back_cost"`` for those
    refitted), and the search coordinates to go on from (``phi``, or the best refit's).
    """
    from ..plant.lines import MAX_LINE_DELAY_PERIODS, whole_periods

    period = pb.start.control_period
    top = min(whole_periods(DELAY_SEARCH_SPAN, period), MAX_LINE_DELAY_PERIODS)
    saved = pb.delay
    rows: list[dict] = []
    best, best_value, since = 0, math.inf, 0
    try:
        for d in range(top + 1):
            pb.delay = d
            fit, held = pb.fit_and_held_costs(phi)
            rows.append({"periods": d, "delay": d * period, "cost": fit, "held_back_cost": held})
            value = held if pb.n_held else fit
            if value < best_value:
                best, best_value, since = d, value, 0
            else:
                since += 1
                if since >= DELAY_SEARCH_PATIENCE:
                    break
        start = phi
        if settings is not None:
            # refit the best and its neighbours; walk on while a neighbour refits better (each refit
            # starts from the one it came from: the fields move with the delay)
            active = np.ones(len(phi), dtype=bool) if active is None else active
            tried = {row["periods"]: row for row in rows}
            refits: dict[int, tuple[float, np.ndarray]] = {}

            def refit(d: int, origin: np.ndarray) -> None:
                if d in refits or not 0 <= d <= top:
                    return
                pb.delay = d
                phi_d, _, _ = local_fit(pb, origin, active, settings.refine_evaluations, settings)
                fit, held = pb.fit_and_held_costs(phi_d)
                row = tried.get(d)
                if row is None:
                    row = tried[d] = {"periods": d, "delay": d * period, "cost": math.nan, "held_back_cost": math.nan}
                    rows.append(row)
                row["refitted_cost"], row["refitted_held_back_cost"] = fit, held
                refits[d] = (held if pb.n_held else fit, phi_d)

            current = best
            refit(current, phi)
            while True:
                for d in (current - 1, current + 1):
                    refit(d, refits[current][1])
                nearby = [d for d in (current - 1, current, current + 1) if d in refits]
                step = min(nearby, key=lambda d: refits[d][0])
                if step == current:
                    break
                current = step
            best, start = current, refits[current][1]
            rows.sort(key=lambda row: row["periods"])
    finally:
        pb.delay = saved
    return best, rows, start
