"""The simulation-error fit: rig fields that make the replayed logs match the measured ones.

Each candidate rig is driven by the logged valve commands (and external force and supply,
where logged) from the logged initial state, through pneuservo's own compiled plant
(``identify/replay.py``); the residual is the difference between its sensor readings and
the measured position and chamber pressures, each signal divided by its measured range
in that log (so millimetres and hundreds of kilopascals weigh alike). The rod position of
a blocked-rod log carries no information and is left out.

The optimiser (:func:`identify`) searches in one or two stages; each is

1. **first guess** — the stage's start and ``starts`` scrambled Sobol points in the
   multi-start box (:attr:`~pneuservo.identify.fields.FitField.box`), all simulated in
   vectorised blocks; the ``refine`` best are each improved by a few iterations of
   :func:`scipy.optimize.least_squares`, in order, until one comes within 2.5 times the
   cost that the measurement noise alone would leave (estimated from the data,
   :meth:`FitProblem.noise_floor`; a model that matches leaves about twice it);
2. **fit** — ``least_squares`` (trust-region reflective, bounds = the fields' allowed
   ranges, ``x_scale="jac"``) from the best, until its tolerances or ``max_evaluations``;
   restarted from where it stopped (a fresh trust region) while the cost stays above 2.5
   times the noise floor and each restart lowers it by 1 % or more.

With both clamped-rod and free-rod logs, the first stage fits the clamped-rod logs alone
(every field they move: valves and dead volumes) from the starting rig — a smooth problem,
with no motion and no impacts — and the second fits all logs from there, drawing first
guesses only for the fields the clamped rod did not move (mass, friction). A free rod's
replay depends on when the rod reaches each end stop, which makes its cost far from convex
when the valves are far off.

The Jacobian is by forward differences, one column per field, every column a lane of the
same vectorised batch as the base point. Fields the logs do not move at all (a zero
Jacobian column: the moving mass in a blocked-rod log) are held at the start and named.

Model structure (``structure`` of :func:`identify`): the *basic* structure fits the fields
asked for, with each valve's ISO 6358 flow-law shape (critical ratio b, subsonic index m)
and spool bandwidth at their start values. A rig whose valves follow another law cannot be
followed by it; when the basic fit leaves more than :data:`STRUCTURE_TRIGGER` times the noise
floor, ``auto`` fits the *extended* structure, which also frees those fields
(:data:`~pneuservo.identify.fields.EXTENDED_FIELDS`, less any the user holds), from the basic
solution with no new first guesses and a budget of ``extended_evaluations``, and keeps it only
when its held-back cost is lower by :data:`STRUCTURE_MARGIN` or more (more fields always lower
the fitted cost; the held-back data were never fitted). Before that fit the extended structure
searches the lines' transport delay (:func:`~pneuservo.identify.delay.delay_search`): the replay's cost is piecewise
constant in it (the loops delay by whole control periods), so there is no gradient to follow;
the basic solution is replayed with each delay of 0, 1, 2 … periods up to
:data:`DELAY_SEARCH_SPAN` (or until the held-back cost has not fallen for
:data:`DELAY_SEARCH_PATIENCE` delays in a row), the best and its two neighbours are refitted
briefly, and the delay of lowest held-back cost after it (fitted cost without held-back data)
is the extended structure's. The fitted rig gets it as ``lines.length``
(:func:`~pneuservo.identify.fields.with_transport_delay`).

Held-back data: every log is cut into blocks of ``holdout_block`` seconds and every
``round(1/holdout)``-th block is not fitted; the replay runs through it and its error is
reported separately (:mod:`pneuservo.identify.report`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..params import ParameterError
from ..plant.rig_params import RigParams
from .delay import DELAY_SEARCH_PATIENCE, DELAY_SEARCH_SPAN, delay_search
from .fields import DELAY_FIELD, FitField, make_fields
from .logs import MeasuredLog, describe_commands, valve_exercised
from .problem import PENALTY, FitProblem, FitSettings, holdout_every, local_fit
from .replay import READINGS

__all__ = ["FitSettings", "FitProblem", "Identification", "identify", "holdout_every", "PENALTY", "STRUCTURES",
           "MAX_FIT_SECONDS", "check_log_length",
           "STRUCTURE_TRIGGER", "STRUCTURE_MARGIN", "DELAY_SEARCH_SPAN", "DELAY_SEARCH_PATIENCE", "delay_search"]

# a Jacobian column this small (relative to the largest) means the logs do not move the field
_INSENSITIVE = 1e-9
# a fit this close to the measurement-noise floor needs no rival and no restart (a matching
# model leaves about twice the floor, FitProblem.noise_floor)
_AT_FLOOR = 2.5
# a restarted local fit is kept if it lowers the cost by at least this fraction
_RESTART_GAIN = 0.01
#: model structures (:func:`identify`)
STRUCTURES = ("auto", "basic", "extended")
#: the most log, in seconds over all the logs of one fit: the search replays every log a few
#: thousand times (docs/identify.md, "Speed": 62 s of logs fitted in about 64 s), so ten minutes of
#: logs take the order of ten minutes to fit; the excitation programmes take 25 s
MAX_FIT_SECONDS = 600.0
#: wall seconds of fitting per second of log, roughly (the same measurement), for the estimate printed first
FIT_SECONDS_PER_LOG_SECOND = 1.0
#: ``auto`` tries the extended structure when the basic one leaves more than this multiple of the
#: noise floor: below it the report calls the model matching well enough (report.UNEXPLAINED),
#: and on pneuservo's own plant the basic fit leaves 1-2×
STRUCTURE_TRIGGER = 10.0
#: ... and keeps it only when its held-back cost (data never fitted) is lower by at least this
#: fraction: six more fields always lower the fitted cost; on unfitted data a gain smaller than
#: this is within what the choice of the held-back blocks changes
STRUCTURE_MARGIN = 0.10


@dataclass
class Identification:
    """The outcome of :func:`identify`.

    Attributes
    ----------
    rig : RigParams
        The fitted rig (the starting rig with the fitted fields replaced).
    start : RigParams
        The starting rig.
    fields : list of FitField
        The fitted fields.
    phi : ndarray
        Their search coordinates at the solution.
    active : ndarray of bool
        Fields the optimiser moved (False: the logs do not move it; held at the start).
    jacobian : ndarray, shape (n_residuals, n_fields)
        Jacobian of the fitted residuals at the solution (zero columns for inactive fields).
    residuals : ndarray
        Fitted residuals at the solution (normalised).
    readings : list of ndarray
        Each log's replay on the fitted rig, shape (n, 3): x (m), p1, p2 (Pa).
    problem : FitProblem
        The logs, masks and scales.
    start_cost, cost : float
        ½ Σ r² at the starting rig and at the solution.
    stages : list of str
        What each stage of the search did, for the report.
    wall_time : float
        Seconds from the first replay to the last.
    message : str
        The final least-squares status.
    noise_floor : float
        The cost measurement noise alone would leave (:meth:`FitProblem.noise_floor`).
    held_cost : float
        ½ Σ r² over the held-back samples at the solution (NaN: nothing held back).
    structure : str
        The model structure of this fit (``basic`` or ``extended``).
    structures : list of dict
        Every structure tried: name, chosen, fields added, fitted and held-back cost,
        unexplained ratio, worst NRMSE (fitted and held back).
    structure_reason : str
        Why this structure was chosen.
    held : dict
        Field → why it was held at its start value (given in --start, --fix, …).
    delay_periods : int
        The lines' transport delay of this structure's replays, whole control periods.
    delay_search : list of dict
        The transport-delay search (extended structure): per delay tried, ``periods``,
        ``delay`` (s), fitted and held-back ``cost``, ``held_back_cost``; empty if not searched.
    """

    rig: RigParams
    start: RigParams
    fields: list[FitField]
    phi: np.ndarray
    active: np.ndarray
    jacobian: np.ndarray
    residuals: np.ndarray
    readings: list[np.ndarray]
    problem: FitProblem
    start_cost: float
    cost: float
    stages: list[str] = field(default_factory=list)
    wall_time: float = 0.0
    message: str = ""
    noise_floor: float = math.nan
    held_cost: float = math.nan
    structure: str = "basic"
    structures: list[dict] = field(default_factory=list)
    structure_reason: str = ""
    held: dict[str, str] = field(default_factory=dict)
    delay_periods: int = 0
    delay_search: list[dict] = field(default_factory=list)

    @property
    def values(self) -> dict[str, float]:
        """Fitted value of every field, in its unit."""
        return {f.name: f.value(p) for f, p in zip(self.fields, self.phi)}

    def nrmse(self) -> dict[str, dict[str, dict[str, float]]]:
        """Normalised RMS error (RMS error / measured range) per log and signal, on the fitted and the held-back samples.

        Returns ``{log name: {signal: {"fit": …, "held": …}}}``; NaN where a log has no
        such samples (a clamped rod's position; no held-back data).
        """
        out: dict[str, dict[str, dict[str, float]]] = {}
        pb = self.problem
        for i, log in enumerate(pb.logs):
            err = pb.normalised(i, self.readings[i]).ravel()
            n3 = np.arange(err.size) % 3
            row = {}
            for s, name in enumerate(READINGS):
                row[name] = {}
                for which, idx in (("fit", pb.fit_index[i]), ("held", pb.held_index[i])):
                    sel = idx[n3[idx] == s]
                    row[name][which] = float(np.sqrt(np.mean(err[sel] ** 2))) if sel.size else math.nan
            out[log.name] = row
        return out


def _check_excitation(logs: list[MeasuredLog], fields: list[FitField]) -> None:
    """A valve whose fields are fitted must act in at least one log; a logged supply cannot be fitted."""
    for valve, section in ((1, "valve_base"), (2, "valve_rod")):
        fitted = [f.name for f in fields if f.section == section]
        if fitted and not any(valve_exercised(log, valve) for log in logs):
            ranges = "; ".join(f"{log.name}: {describe_commands(log, valve)}" for log in logs)
            raise ParameterError(
                f"u{valve} never moves the rod or changes p{valve} in any log ({ranges}): {section}'s fields "
                f"({', '.join(fitted)}) cannot be fitted; excite valve {valve} or leave them out of --fit")
    logged = [log.p_supply is not None for log in logs]
    if any(f.name == "supply.pressure" for f in fields) and all(logged):
        raise ParameterError("--fit supply.pressure: every log has its supply pressure logged (p_supply), which the "
                             "replay uses; there is nothing to fit")


def check_log_length(logs: list[MeasuredLog]) -> float:
    """The logs' total length, s; a ParameterError naming each log's length when it is above
    :data:`MAX_FIT_SECONDS` (checked before any replay)."""
    total = float(sum(log.duration for log in logs))
    if total > MAX_FIT_SECONDS:
        each = ", ".join(f"{log.name} {log.duration:.0f} s" for log in logs[:4]) + (" …" if len(logs) > 4 else "")
        raise ParameterError(f"logs: {total:.0f} s in all ({each}); identify fits at most {MAX_FIT_SECONDS:g} s of logs "
                             f"in one call (about {FIT_SECONDS_PER_LOG_SECOND:g} s of fitting per second of log: this "
                             f"would take about {total * FIT_SECONDS_PER_LOG_SECOND / 60:.0f} min); cut the logs to "
                             "their excitation (the programmes of `pneuservo excitation` take 25 s)")
    return total


def identify(logs: list[MeasuredLog], start: RigParams | None = None, fit: tuple[str, ...] | list[str] | None = None,
             settings: FitSettings | None = None,
             progress: Callable[[str], Any] | None = None, *, structure: str = "auto",
             extension: tuple[str, ...] | list[str] | None = None,
             held: dict[str, str] | None = None) -> Identification:
    """Fit rig fields to measured logs by simulation-error minimisation.

    Parameters
    ----------
    logs : list of MeasuredLog
        The measurements (:func:`pneuservo.identify.logs.read_log`).
    start : RigParams, optional
        The starting rig; its other fields are taken as known (geometry, supply, payload,
        loads, sensors). Default: the paper's rig.
    fit : sequence of str, optional
        Dotted field names (default :data:`~pneuservo.identify.fields.DEFAULT_FIELDS`;
        :func:`~pneuservo.identify.fields.fit_fields` derives them from what a user said).
    settings : FitSettings, optional
        Search settings.
    progress : callable, optional
        Called with one line of text after each stage.
    structure : {"auto", "basic", "extended"}
        Model structure. ``basic``: the ``fit`` fields only. ``extended``: then also the
        ``extension`` fields (each valve's flow-law shape and spool bandwidth), from the basic
        solution. ``auto``: the extended structure is tried when the basic one leaves more than
        :data:`STRUCTURE_TRIGGER` times the noise floor, and kept only when its held-back cost is
        lower by :data:`STRUCTURE_MARGIN` or more.
    extension : sequence of str, optional
        Fields the extended structure adds (default: the
        :data:`~pneuservo.identify.fields.EXTENDED_FIELDS` not in ``fit``). The extended
        structure also searches the lines' transport delay (:func:`~pneuservo.identify.delay.delay_search`) unless
        ``held`` holds :data:`~pneuservo.identify.fields.DELAY_FIELD`.
    held : dict, optional
        Field → why it is held at its start (for the report; :attr:`FieldChoice.held`).

    Returns
    -------
    Identification
        Of the chosen structure (:attr:`Identification.structures` lists those tried).

    Raises
    ------
    ParameterError
        No logs, an unknown field, a valve whose fields are fitted but that never acts.
    """
    from .fields import DEFAULT_FIELDS, EXTENDED_FIELDS

    if not logs:
        raise ParameterError("identify: give at least one log")
    if structure not in STRUCTURES:
        raise ParameterError(f"--structure {structure}: allowed: {', '.join(STRUCTURES)}")
    start = RigParams() if start is None else start
    if not isinstance(start, RigParams):
        raise ParameterError(f"identify: start must be RigParams, got {type(start).__name__}")
    settings = FitSettings() if settings is None else settings
    for log in logs:
        if abs(log.period - start.control_period) > 1e-9 * start.control_period:
            raise ParameterError(f"{log.source}: read with a {log.period:g} s period, the rig's is {start.control_period:g} s")
    total = check_log_length(logs)
    names = tuple(DEFAULT_FIELDS if fit is None else fit)
    fields = make_fields(names, start)
    extra = tuple(n for n in (EXTENDED_FIELDS if extension is None else extension)
                  if n not in names and n != DELAY_FIELD)
    search_delay = DELAY_FIELD not in (held or {})
    _check_excitation(logs, fields)
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    stages: list[str] = []

    def note(text: str) -> None:
        stages.append(text)
        say(text)

    if total * FIT_SECONDS_PER_LOG_SECOND > 60.0:  # a long fit says so before its first silent stage
        say(f"fitting {total:.0f} s of logs: expect about {total * FIT_SECONDS_PER_LOG_SECOND / 60:.0f} min "
            "(a line after each stage)")

    basic = _fit_structure(logs, start, fields, settings, note, None)
    basic.structure = "basic"
    basic.delay_periods = start.line_delay_periods
    tried = [basic]
    basic_ratio = basic.cost / basic.noise_floor if basic.noise_floor > 0 else math.inf
    chosen, reason = basic, ""
    if structure == "basic":
        reason = "--structure basic"
    elif not extra and not search_delay:
        reason = "the extended structure's fields and the transport delay are all fitted already or held fixed"
    elif structure == "auto" and basic_ratio <= STRUCTURE_TRIGGER:
        reason = (f"the basic structure leaves {basic_ratio:.1f}× the noise floor (at most {STRUCTURE_TRIGGER:g}×): "
                  "nothing for the extended one to explain")
    else:
        delay, searched = start.line_delay_periods, []
        if search_delay:
            delay, searched, phi_delay = delay_search(basic.problem, basic.phi, basic.active, settings)
            d_ms = delay * start.control_period * 1e3
            refitted = [str(row["periods"]) for row in searched if "refitted_cost" in row]
            note(f"extended structure: transport delay {delay} periods ({d_ms:g} ms), the lowest "
                 f"{'held-back' if basic.problem.n_held else 'fitted'} cost of the basic solution replayed with "
                 f"0 … {searched[-1]['periods']} periods and refitted briefly with {', '.join(refitted)}")
        else:
            phi_delay = basic.phi
        note(f"extended structure: also fitting {', '.join(extra) or 'nothing more'}, from the basic solution"
             + (" refitted with that delay" if search_delay else ""))
        fields_ext = make_fields(names + extra, start)
        phi0 = np.zeros(len(fields_ext))
        phi0[: len(fields)] = phi_delay
        ext_settings = dataclasses.replace(settings, starts=0, refine=1, max_evaluations=settings.extended_evaluations,
                                           restarts=min(settings.restarts, 1))
        try:
            extended = _fit_structure(logs, start, fields_ext, ext_settings, note, phi0, label="extended structure",
                                      delay=delay)
        except ParameterError as exc:
            if structure == "extended":
                raise
            extended = None  # e.g. it ended on a critical ratio above the laminar band's start: no rig
            reason = f"the extended structure's fit failed ({exc}): the basic one is kept"
        if extended is not None:
            extended.structure = "extended"
            extended.delay_periods = delay
            extended.delay_search = searched
            tried.append(extended)
        if extended is None:
            pass
        elif structure == "extended":
            chosen, reason = extended, "--structure extended"
        elif not math.isfinite(basic.held_cost) or basic.problem.n_held == 0:
            reason = "no held-back data to compare the structures on (--holdout 0 or short logs): the simpler one is kept"
        else:
            gain = 1.0 - extended.held_cost / basic.held_cost if basic.held_cost > 0 else 0.0
            if gain >= STRUCTURE_MARGIN:
                chosen, reason = extended, (f"its held-back cost is {100 * gain:.0f} % lower than the basic "
                                            f"structure's (at least {100 * STRUCTURE_MARGIN:.0f} % needed)")
            else:
                reason = (f"the extended structure's held-back cost is {abs(100 * gain):.0f} % "
                          f"{'lower' if gain >= 0 else 'higher'} than the basic one's (at least "
                          f"{100 * STRUCTURE_MARGIN:.0f} % lower needed to keep it): the simpler one is kept")
    searched_in = [s for s in tried if s.delay_search]
    if searched_in:  # the delay found, whichever structure is kept
        ext = searched_in[0]
        reason += (f"; transport delay found: {ext.delay_periods} control periods "
                   f"({ext.delay_periods * start.control_period * 1e3:g} ms"
                   + (f", {DELAY_FIELD} = {ext.rig.lines.length:.4g} m in the fitted rig)" if ext is chosen
                      else ", not in the fitted rig: the basic structure is kept)"))
    note(f"structure: {chosen.structure} ({reason})")
    chosen.structures = [_structure_summary(s, s is chosen, names) for s in tried]
    chosen.structure_reason = reason
    chosen.stages = stages
    chosen.held = dict(held or {})
    chosen.wall_time = time.perf_counter() - t0
    others = [s for s in tried if s is not chosen]
    chosen.problem.lane_runs += sum(s.problem.lane_runs for s in others)
    chosen.problem.simulated_seconds += sum(s.problem.simulated_seconds for s in others)
    return chosen


def _structure_summary(ident: Identification, chosen: bool, basic_names: tuple[str, ...]) -> dict[str, Any]:
    """What the report says of one structure tried: fields added, fitted and held-back errors."""
    worst = {}
    nrmse = ident.nrmse()
    for which in ("fit", "held"):
        values = [v[which] for row in nrmse.values() for v in row.values() if math.isfinite(v[which])]
        worst[which] = max(values) if values else math.nan
    floor = ident.noise_floor
    return {
        "name": ident.structure, "chosen": chosen,
        "fields_added": [f.name for f in ident.fields if f.name not in basic_names],
        "cost": ident.cost, "held_back_cost": ident.held_cost,
        "unexplained": ident.cost / floor if floor > 0 else math.nan,
        "nrmse_worst": worst,
        "transport_delay_periods": ident.delay_periods,
        "transport_delay": ident.delay_periods * ident.start.control_period,
        "delay_search": list(ident.delay_search),
    }


def _fit_structure(logs: list[MeasuredLog], start: RigParams, fields: list, settings: FitSettings,
                   note: Callable[[str], None], phi0: np.ndarray | None, label: str = "",
                   delay: int | None = None) -> Identification:
    """One model structure fitted: the search of the module docstring (from the start rig, or from ``phi0``
    with no first-guess draws and no clamped-rod stage), then the Jacobian and readings at the solution.
    ``delay``: the lines' transport delay of every candidate, whole control periods (default: the
    start's lines; :class:`FitProblem`); the fitted rig has it."""
    t0 = time.perf_counter()
    pb = FitProblem(logs, start, fields, settings, delay=delay)
    n = len(fields)
    prefix = f"{label}: " if label else ""
    start_cost = float(pb.cost([np.zeros(n)])[0])
    phi = np.zeros(n) if phi0 is None else np.asarray(phi0, dtype=float).copy()
    active = _sensitive(pb, phi, np.ones(n, dtype=bool))
    if not np.any(active):
        raise ParameterError("identify: none of the fitted fields changes the replayed signals; the logs do not "
                             "excite what is being fitted")
    not_moved = [f.name for f, a in zip(fields, active) if not a]
    if not_moved:
        note(f"{prefix}not moved by the logs, held at the start: {', '.join(not_moved)}")
    blocked = [log for log in logs if log.blocked]
    if phi0 is None and blocked and len(blocked) < len(logs):
        # the clamped rod first: a smooth problem (no motion, no impacts) that settles the valves
        # and the flow-to-volume ratio; the moving rod then only adds what it alone shows
        clamped = FitProblem(blocked, start, fields, settings, delay=delay)
        seen = _sensitive(clamped, phi, active)
        if np.any(seen):
            phi, cost, _ = _search(clamped, phi, seen, seen, settings, note, "clamped-rod logs")
            pb.lane_runs += clamped.lane_runs
            pb.simulated_seconds += clamped.simulated_seconds
        draw = active & ~seen
    else:
        draw = active if phi0 is None else np.zeros(n, dtype=bool)
    phi, cost, res = _search(pb, phi, active, draw, settings, note, f"{label or 'all logs'}")
    # the solution: Jacobian for the confidence intervals, readings for the report
    residuals, jac_active = pb.jacobian(phi, active)
    jacobian = np.zeros((len(residuals), n))
    jacobian[:, active] = jac_active
    readings, _ = pb.readings([phi])
    held_r = pb.residual_vectors([phi], "held")[0]
    rig = pb.rig_at(phi)
    if rig is None:  # inside the bounds every field is in its range; a relation between fields was broken
        raise ParameterError("identify: the fit ended on values that make no valid rig (e.g. a rod as wide as the "
                             "bore); leave one of the related fields out of --fit")
    return Identification(
        rig=rig, start=start, fields=fields, phi=phi, active=active, jacobian=jacobian, residuals=residuals,
        readings=[r[0] for r in readings], problem=pb, start_cost=start_cost, cost=cost,
        wall_time=time.perf_counter() - t0, message=str(res.message), noise_floor=pb.noise_floor(),
        held_cost=0.5 * float(held_r @ held_r) if held_r.size else math.nan,
    )


def _sensitive(pb: FitProblem, phi: np.ndarray, among: np.ndarray) -> np.ndarray:
    """Which of the ``among`` fields move ``pb``'s replayed signals at all (a non-zero Jacobian column)."""
    _, jac = pb.jacobian(phi, among)
    norms = np.linalg.norm(jac, axis=0)
    out = np.zeros(len(among), dtype=bool)
    out[np.flatnonzero(among)] = norms > _INSENSITIVE * max(norms.max(initial=0.0), 1e-300)
    return out


def _search(pb: FitProblem, phi0: np.ndarray, active: np.ndarray, draw: np.ndarray, settings: FitSettings,
            note: Callable[[str], None], what: str):
    """Multi-start, short local fits, final local fit of the ``active`` fields of ``pb`` from ``phi0``.

    First guesses: ``phi0`` and ``settings.starts`` Sobol points that differ from it in the
    ``draw`` fields only (within their multi-start boxes). Returns ``(phi, cost, result)``.
    """
    from scipy.stats import qmc

    fields = pb.fields
    candidates = [phi0.copy()]
    drawn = np.flatnonzero(draw)
    if settings.starts > 0 and drawn.size:
        u = qmc.Sobol(drawn.size, scramble=True, seed=settings.seed).random(settings.starts)
        lo = np.array([fields[j].box[0] for j in drawn])
        hi = np.array([fields[j].box[1] for j in drawn])
        for row in lo + u * (hi - lo):
            c = phi0.copy()
            c[drawn] = row
            candidates.append(c)
    costs = pb.cost(candidates)
    order = np.argsort(costs)
    note(f"{what}: first guesses: the start (cost {costs[0]:.4g}) and {len(candidates) - 1} Sobol points; "
         f"best cost {costs[order[0]]:.4g}")
    def local(start: np.ndarray, evaluations: int):
        return local_fit(pb, start, active, evaluations, settings)

    # refine the best first guesses briefly (until one comes near the noise floor), then fit from the best
    floor = pb.noise_floor()
    refined = []
    for k in order[: settings.refine]:
        phi, cost, _ = local(candidates[k], settings.refine_evaluations)
        refined.append((cost, phi))
        if cost < _AT_FLOOR * floor:
            break
    refined.sort(key=lambda c: c[0])
    note(f"{what}: short fits of the {len(refined)} best: costs " + ", ".join(f"{c:.4g}" for c, _ in refined)
         + f" (measurement noise alone: ≈ {floor:.4g})")
    phi, cost, res = local(refined[0][1], settings.max_evaluations)
    evaluations = res.nfev
    for _ in range(settings.restarts):
        # above the noise floor a collapsed trust region (a slightly rough valley: the friction
        # terms trade off) often ends the search early; a fresh one goes on from there
        if cost < _AT_FLOOR * floor:
            break
        phi2, cost2, res2 = local(phi, settings.max_evaluations)
        evaluations += res2.nfev
        if cost2 > (1.0 - _RESTART_GAIN) * cost:
            break
        phi, cost, res = phi2, cost2, res2
    note(f"{what}: final fit: cost {cost:.4g} after {evaluations} evaluations ({res.message})")
    return phi, cost, res
