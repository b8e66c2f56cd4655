"""A valve-command programme on a rig through the runtime: ``pneuservo run PROGRAMME.toml --io io.toml``.

A programme (:class:`~pneuservo.sim.programme.Programme`, the files ``pneuservo excitation``
writes) fixes both valve commands of every control sample in advance. :func:`pneuservo.rt.session.play`
of its plan (:func:`~pneuservo.sim.plan.prepare_programme` with ``io``) plays it open loop through
the same machinery as a closed-loop run: each period the loop reads the sensors, applies
every safety rule of ``[io.safety]`` (position and pressure limits, NaN, misses, link
faults, signals, backend errors: both valves to 5 V, latched), writes the programme's
``u1``, ``u2`` of that sample (:meth:`Programme.commands`) and logs the row; however the
run ends, both valves end at 5 V. The step source is the programme's command table
(:func:`programme_source`) in place of a controller; the log has the closed-loop log's
columns (:func:`pneuservo.rt.recorder.log_columns`, without controller signals), so
``pneuservo identify LOG`` reads it unchanged: ``u1_cmd``, ``u2_cmd`` are the commands
written, ``u1``, ``u2`` the voltages the valves got as far as the backend knows them.

The rod:

* **blocked** programmes (``blocked = true``) need the rod clamped. On a real rig the caller
  says it is (``rod_clamped``; the CLI asks, or takes ``--rod-clamped``), else the run is
  refused. While it plays, a rod that moves more than :data:`CLAMP_TOLERANCE` from where it
  stood at the first sample is taken as not clamped: the commands go to 5 V and the fault
  flag trips the safe state (``controller_fault_samples`` later). The simulated backends
  clamp their rod at mid-stroke (``mechanics.blocked``, as
  :func:`pneuservo.identify.excitation.simulate_programme` does); a simulated backend that
  cannot be told to is refused.
* **free** programmes drive the rod to its end stops; the position limits of ``[io.safety]``
  must contain the stroke (else the programme trips by design at the first stop) and lie
  within :data:`LIMIT_MARGIN` of the stroke beyond it (else a runaway reading would not stop
  it): :func:`limit_problem`.

The simulated plant: the backends build it from a *carrier* scenario
(:func:`programme_scenario`: the rig changes, the duration, the noise seed; its controller
is never stepped), so the HIL server (:mod:`pneuservo.rt.hil`) builds the same rig. The
in-process ``sim`` backend starts it at rest at atmospheric pressure, as
:func:`~pneuservo.identify.excitation.simulate_programme` does, so the sim backend's log is
that simulation's, sample for sample; the HIL server starts it where the carrier's plan puts its
plant (:func:`pneuservo.sim.instance.instantiate`: at rest, pressurised).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

import numpy as np

from ..constants import SAFE_COMMAND
from ..params import ParameterError
from ..sim.programme import Programme
from .config import IoConfig
from .io import RunContext, backend_class
from .safety import Trip, TripReason
from .session import RunDescription, RunOutput, RunReport, StepSource, _play_source

__all__ = ["programme_source", "programme_scenario", "programme_problem", "limit_problem",
           "clamp_problem", "length_problem", "programme_samples", "CLAMP_TOLERANCE", "LIMIT_MARGIN", "MODE",
           "MAX_PROGRAMME_DURATION"]

#: how far (m) the rod of a clamped-rod programme may move from its first measured position
CLAMP_TOLERANCE = 1.0e-3
#: how far beyond the stroke the position limits of a free-rod programme may lie, as a fraction of the stroke
LIMIT_MARGIN = 0.1
#: the ``mode`` of a programme's log (``sim/open_loop.py`` writes the same)
MODE = "open_loop"

#: the longest programme, s (a scenario's longest duration, sim/scenario.py)
MAX_PROGRAMME_DURATION = 36000.0
# the programme's state array: fault flag, first measured position (m), travel from it when the flag was set (m)
_FAULT, _X0, _TRAVEL = 0, 1, 2
# the carrier's reference signals, not a programme's (it has no reference)
_CARRIER_SIGNALS = ("x_d", "v_d", "a_d", "e_x")
# backends whose plant is built from the carrier scenario (its rig changes clamp the rod), or told to clamp it
_CLAMPING_BACKENDS = ("sim", "udp", "plant", "fmu")
# an allowed programme name: it is the stem of the output files (as a scenario's, sim/scenario.py)
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,99}")


def programme_source(programme: Programme, period: float, clamp_tolerance: float = CLAMP_TOLERANCE) -> StepSource:
    """The loop's step source of ``programme`` at the control ``period`` (s).

    The table handed to the step is ``(u1, u2, NaN)`` per sample (the ``ref`` column of the
    log is NaN: nothing is tracked). A blocked programme's step watches the measured
    position (:data:`CLAMP_TOLERANCE`) and sets the fault flag, with both commands at 5 V
    from then on, once the rod has moved.
    """
    u1, u2 = programme.commands(period)
    table = np.column_stack([u1, u2, np.full(len(u1), math.nan)])
    state = np.array([0.0, math.nan, 0.0])
    if not programme.blocked:
        return StepSource(_free_step, state, table, (), -1, -1, 2)
    tol = float(clamp_tolerance)

    def clamped_step(meas, r, out) -> None:
        if state[_FAULT] == 0.0:
            x = meas[1]
            x0 = state[_X0]
            if x0 != x0:  # the first sample: where the clamp holds the rod
                state[_X0] = x
            elif abs(x - x0) > tol:
                state[_FAULT] = 1.0
                state[_TRAVEL] = x - x0
        if state[_FAULT] != 0.0:
            out[0] = out[1] = SAFE_COMMAND
        else:
            out[0] = r[0]
            out[1] = r[1]

    return StepSource(clamped_step, state, table, (), _FAULT, -1, 2)


def _free_step(meas, r, out) -> None:
    out[0] = r[0]
    out[1] = r[1]


def programme_scenario(programme: Programme, rig, n: int, seed: int = 0):
    """The carrier scenario a simulated backend builds its plant from: ``programme``'s rig changes
    (:meth:`Programme.played_rig`: clamped at mid-stroke or free), ``n`` samples, the noise ``seed``.

    A position scenario whose constant reference is mid-stroke (where a free rod starts)
    for the PID baseline; neither is used while the programme plays.
    """
    from ..sim.references import ConstantRef
    from ..sim.scenario import ControllerKind, Mode, Scenario

    played = programme.played_rig(rig).mechanics
    mech: dict[str, Any] = {"blocked": played.blocked}
    if played.blocked:
        mech["blocked_position"] = played.blocked_position
    period = rig.control_period
    return Scenario(name=programme.name, description=f"carrier of the valve programme {programme.name!r} "
                    "(rt/programme.py): its rig, duration and noise seed; the controller is not used",
                    mode=Mode.POSITION, controller=ControllerKind.PID, duration=n * period, seed=seed,
                    reference=ConstantRef(rig.cylinder.stroke / 2), rig={"mechanics": mech}, metrics_start=0.0)


def limit_problem(programme: Programme, io: IoConfig, rig) -> str | None:
    """Why ``[io.safety]`` does not suit ``programme`` on ``rig`` (the base rig, before the
    programme's clamp) (one line), or None.

    Both kinds fill the chambers to supply and exhaust them to atmosphere: ``p_max`` must
    lie above the supply pressure (with its ripple), ``p_min`` below atmospheric. A free
    programme drives the rod to both end stops: ``[x_min, x_max]`` must contain ``[0,
    stroke]`` and lie within :data:`LIMIT_MARGIN` × stroke of it. A blocked programme's
    clamp position (mid-stroke) must lie inside the position limits.
    """
    s = io.safety
    stroke = rig.cylinder.stroke
    sup = rig.supply
    p_top = sup.pressure + sup.ripple_amplitude
    name = programme.name
    if not s.p_max > p_top:
        return (f"io.safety.p_max = {s.p_max / 1e3:g} kPa: the programme {name!r} fills the chambers to the supply "
                f"({p_top / 1e3:g} kPa abs) and would trip there; set p_max above it (and below the sensors' range)")
    if not s.p_min < sup.atmospheric_pressure:
        return (f"io.safety.p_min = {s.p_min / 1e3:g} kPa: the programme {name!r} exhausts the chambers to "
                f"atmosphere ({sup.atmospheric_pressure / 1e3:g} kPa) and would trip there; set p_min below it")
    mm = 1e3
    if programme.blocked:
        clamp = programme.played_rig(rig).mechanics.blocked_position
        if not s.x_min < clamp < s.x_max:
            return (f"io.safety.x_min, x_max = [{s.x_min * mm:g}, {s.x_max * mm:g}] mm: the clamped-rod programme "
                    f"{name!r} holds the rod at mid-stroke ({clamp * mm:g} mm), outside them")
        return None
    margin = LIMIT_MARGIN * stroke
    allowed = f"allowed for this programme: x_min in [{-margin * mm:g}, 0] mm, x_max in [{stroke * mm:g}, " \
              f"{(stroke + margin) * mm:g}] mm (the rig's stroke is {stroke * mm:g} mm)"
    if s.x_min > 0.0:
        return (f"io.safety.x_min = {s.x_min * mm:g} mm lies inside the stroke: the free-rod programme {name!r} drives "
                f"the rod to both end stops and would trip at the first; {allowed}")
    if s.x_max < stroke:
        return (f"io.safety.x_max = {s.x_max * mm:g} mm lies inside the stroke: the free-rod programme {name!r} drives "
                f"the rod to both end stops and would trip at the first; {allowed}")
    if s.x_min < -margin:
        return (f"io.safety.x_min = {s.x_min * mm:g} mm lies more than {LIMIT_MARGIN:.0%} of the stroke below it: "
                f"a runaway reading would not stop the free-rod programme {name!r} (limits set for another rig?); "
                f"{allowed}")
    if s.x_max > stroke + margin:
        return (f"io.safety.x_max = {s.x_max * mm:g} mm lies more than {LIMIT_MARGIN:.0%} of the stroke beyond it: "
                f"a runaway reading would not stop the free-rod programme {name!r} (limits set for another rig?); "
                f"{allowed}")
    return None


def clamp_problem(programme: Programme, io: IoConfig, rod_clamped: bool) -> str | None:
    """Why ``programme`` may not be played on the backend of ``io`` as the rod is (one line), or None."""
    backend = getattr(io.backend, "value", io.backend)
    if not programme.blocked:
        if rod_clamped:
            return (f"--rod-clamped: the programme {programme.name!r} is a free-rod programme (blocked = false); "
                    "unclamp the rod and leave the flag out")
        return None
    if backend in _CLAMPING_BACKENDS:
        return None
    if backend_class(backend).caps.simulated:
        return (f"io.backend = {backend!r}: a simulated plant this runtime cannot clamp; the clamped-rod programme "
                f"{programme.name!r} plays on the sim or udp backend (pneuservo's plant) or on a real rig")
    if not rod_clamped:
        return (f"the programme {programme.name!r} is for a clamped rod (blocked = true): clamp the rod at mid-stroke "
                "first and confirm it (--rod-clamped); without a clamp its full-open steps slam the rod into the end "
                "stops")
    return None


def programme_samples(programme: Programme, period: float) -> int:
    """The control samples ``programme`` fills at ``period`` (s), counted without building its commands
    (each segment at least one sample, as :meth:`~pneuservo.sim.programme.Segment.commands`)."""
    return int(sum(max(int(round(s.duration / period)), 1) for s in programme.segments))


def length_problem(programme: Programme, period: float) -> str | None:
    """Why ``programme`` is too long to play at ``period`` (s), one line with the memory it would need,
    or None: its total length must be at most :data:`MAX_PROGRAMME_DURATION` and its tables (commands,
    log, result) must fit in the memory available (:func:`pneuservo.sim.guards.check_run_memory`).
    Checked before anything is allocated."""
    from ..sim.guards import BYTES_PER_SAMPLE, check_run_memory

    total = programme.duration
    n = programme_samples(programme, period)
    need = n * BYTES_PER_SAMPLE
    what = (f"programme {programme.name!r}: {len(programme.segments)} segments, {total:g} s in all "
            f"({n} control samples at {period:g} s, about {need / 1e9:.3g} GB of memory)")
    if not total <= MAX_PROGRAMME_DURATION:
        return f"{what}; a programme may last at most {MAX_PROGRAMME_DURATION:g} s: split it into several files"
    try:
        check_run_memory(n, f"programme {programme.name!r} ({total:g} s)")
    except ParameterError as exc:
        return str(exc)
    return None


def programme_problem(programme: Programme, io: IoConfig, rig, rod_clamped: bool,
                      check_limits: bool = True) -> str | None:
    """The first reason ``programme`` cannot be played on the backend of ``io`` with the rig ``rig`` (its base rig,
    before the programme's clamp), one line, or None: its name (the file stem), its length, the clamp
    (:func:`clamp_problem`) and, with ``check_limits``, the safety limits (:func:`limit_problem`)."""
    if not _NAME.fullmatch(programme.name):
        return (f"programme name = {programme.name!r}: must be 1-100 letters, digits, '_', '-' or '.', starting with "
                "a letter or digit (it names the output files)")
    too_long = length_problem(programme, rig.control_period)
    if too_long:
        return too_long
    n = programme_samples(programme, rig.control_period)
    if n < 2:
        return (f"programme {programme.name!r}: {n} control sample at control_period = {rig.control_period:g} s; "
                "a programme needs at least 2")
    return clamp_problem(programme, io, rod_clamped) or (
        limit_problem(programme, io, rig) if check_limits else None)


def _play_programme(plan, out: RunOutput) -> RunReport:
    """Play the programme of ``plan`` (:func:`~pneuservo.sim.plan.prepare_programme` on the rig of
    ``plan.io``) open loop on that rig; both valves end at 5 V however the run ends. What
    :func:`pneuservo.rt.session.play` does with a programme plan.

    ``out`` (:class:`~pneuservo.rt.session.RunOutput`): besides the files, ``rod_clamped`` (the
    operator confirmed the rod is clamped: a blocked programme on a real rig needs it, a free one
    refuses it) and ``check_limits`` (refuse safety limits that do not suit the programme,
    :func:`limit_problem`; False plays it anyway, the limits still trip the safe state). The plan's
    noise seed is the simulated backends' sensor-noise seed.

    Raises
    ------
    ParameterError
        The programme cannot be played as asked (:func:`clamp_problem`, :func:`limit_problem`,
        its name, its length, a plan without sensor noise); nothing was written and no valve moved.
    """
    from ..sim.instance import instantiate
    from ..sim.plan import prepare
    from ..sim.scenario import scenario_to_dict
    from .results import result_from_log

    programme, io, base, rod_clamped = plan.programme, plan.io, plan.rig_base, out.rod_clamped
    if not plan.noise:
        raise ParameterError("plan.noise = false: a programme on a rig has the sensors' own noise (the simulated "
                             "backends' from the rig's sensors table); prepare it with noise=True")
    problem = programme_problem(programme, io, base, rod_clamped, out.check_limits)
    if problem:
        raise ParameterError(problem)
    source = programme_source(programme, base.control_period)
    carrier = programme_scenario(programme, base, source.n, plan.seed)
    setup = instantiate(prepare(carrier, rig=base, rig_defaults=False))
    if programme.blocked and not setup.rig.mechanics.blocked:  # pragma: no cover - the carrier's rig clamps it
        raise ParameterError(f"the simulated rig cannot clamp the rod for the programme {programme.name!r}")
    backend_name = getattr(io.backend, "value", io.backend)
    if backend_name == "sim":
        _start_at_rest(setup)
    description = {"kind": "programme", "programme": programme.name, "blocked": programme.blocked,
                   "clamp_tolerance": CLAMP_TOLERANCE if programme.blocked else None}
    pdict = programme.to_dict()
    desc = RunDescription(programme.name, MODE, "programme", "programme",
                          meta={"mode": MODE, "programme": pdict, "scenario": scenario_to_dict(setup.scenario)},
                          summary={"programme": programme.name, "blocked": programme.blocked,
                                   "rod_clamped_confirmed": bool(rod_clamped) if programme.blocked else None})
    state = source.state

    def make_result(names, table, rt_meta, truth):
        view = dataclasses.replace(setup, controller=dataclasses.replace(setup.controller, record=(),
                                                                         description=description))
        result = result_from_log(view, names, table, rt_meta, truth=truth)
        for name in _CARRIER_SIGNALS:
            if name in result.signals:
                del result.signals[name]
                result.units.pop(name, None)
        meta = result.metadata
        meta["mode"] = MODE
        meta["programme"] = pdict
        rod = "rod clamped" if programme.blocked else "rod free"
        meta["title"] = f"{programme.name}: valve programme, {rod} — rt {backend_name}"
        return result

    def explain_trip(trip: Trip) -> Trip:
        if trip.reason is TripReason.CONTROLLER_FAULT and state[_FAULT]:
            return Trip(trip.reason, trip.index, trip.t,
                        f"the rod moved {abs(state[_TRAVEL]) * 1e3:.2f} mm from where it stood at the start (more "
                        f"than {CLAMP_TOLERANCE * 1e3:g} mm): the programme {programme.name!r} is for a clamped "
                        "rod; is it clamped?")
        return trip

    return _play_source(setup, source, desc, io, RunContext(setup, False, None, io.rig), make_result, out,
                        explain_trip=explain_trip)


def _start_at_rest(setup) -> None:
    """The in-process plant at rest, spools centred, chambers at atmospheric pressure (as
    :func:`pneuservo.identify.excitation.simulate_programme` starts), its sensor filters settled there."""
    from ..plant.rig import Rig
    from ..plant.sensors import sensors_init

    a = setup.arrays
    a.x[:] = Rig(setup.rig).initial_state()
    sensors_init(a.x, a.sensor_p, 0.0, a.sstate)
