"""Assemble a :class:`~pneuservo.sim.scenario.Scenario`'s run: build rig, references, controller; loop; wrap.

(About 550 lines: a run's assembly — including the memoised tables and templates a batch
prepares its runs from — and its loop call; one path from scenario to result, which
:func:`pneuservo.sim.execute.simulate`, the batch and the real-time runtime share. The record
table becomes a SimResult in sim/record.py; the deadband-learning rules are sim/learning.py.)

A plan (:func:`pneuservo.sim.plan.prepare`) is turned into a :class:`RunSetup` here
(:func:`pneuservo.sim.instance.instantiate`): the rig from the base rig plus the scenario's
overrides (:func:`build_rig`), the per-sample reference, disturbance and noise tables (noise
from the scenario's seed), the controller (the paper's, with a deadband calibration if given,
or a baseline: :func:`build_controller`). :func:`run_setup` runs the compiled closed loop (or a
Python controller through the same per-sample plant kernels) and returns a
:class:`~pneuservo.sim.result.SimResult`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..layouts import Ref, RigState
from ..params import ParameterError, deep_merge, from_dict, to_dict
from ..plant.rig import Rig
from ..plant.rig_params import RigParam, RigParams, default_rig
from ..plant.sensors import new_sensor_state, sensors_init
from ..plant.valve import ValveParam
from .caches import CACHES
from .closed_loop import (
    KernelController,
    LoopArrays,
    RecordColumn,
    run_kernel_loop,
    run_python_controller,
)
from .disturbances import DistColumn, SensorNoise, build_disturbance_table
from .guards import check_run_memory
from .noise import draw_noise
from .record import result_from_parts
from .reference_table import build_reference_table
from .result import SimResult
from .scenario import ControllerKind, Mode, Scenario

__all__ = ["run_setup", "learned_calibration", "build_rig", "build_controller", "kernel_kind", "RunSetup",
           "draw_noise", "result_from_record", "raise_divergence", "check_scenario"]


def build_rig(scenario: Scenario, base: RigParams | None = None) -> RigParams:
    """The scenario's rig: ``base`` (default rig) + disturbance rig changes + ``scenario.rig``.

    Force modes clamp the rod (blocked at mid-stroke unless the scenario says otherwise;
    paper §4.2, docs/controller.md §12.10).
    """
    changes: list[dict] = []
    if scenario.mode is not Mode.POSITION:
        changes.append({"mechanics": {"blocked": True}})
    for d in scenario.disturbances:
        if hasattr(d, "rig_overrides"):
            changes.append(d.rig_overrides())
    noise = [d for d in scenario.disturbances if isinstance(d, SensorNoise)]
    if noise:
        changes.append({"sensors": {"noise_position": noise[-1].position_std,
                                    "noise_pressure": noise[-1].pressure_std}})
    changes.append(scenario.rig)
    base = base if base is not None else default_rig()
    return _merged_rig(base, json.dumps(changes, sort_keys=True, default=repr))


# A batch builds the same rig and controller parts for many seeds: the frozen, immutable
# results are memoised on hashable keys (the changes as JSON text): CACHES.rigs, CACHES.apc_parts.
def _merged_rig(base: RigParams, changes_json: str) -> RigParams:
    return CACHES.rigs.cached((base, changes_json), lambda: _merge_rig(base, changes_json))


def _merge_rig(base: RigParams, changes_json: str) -> RigParams:
    data = to_dict(base)
    for change in json.loads(changes_json):
        data = deep_merge(data, change)
    return from_dict(RigParams, data, path="rig")


def _apc_parts(scenario: Scenario, rig: RigParams):
    key = (json.dumps(scenario.apc, sort_keys=True, default=repr), rig.control_period, rig.supply.pressure,
           scenario.adapt_b0, scenario.adapt_deadband, scenario.adapt_theta)
    return CACHES.apc_parts.cached(key, lambda: _build_apc_parts(*key))


def _build_apc_parts(apc_json: str, control_period: float, supply_pressure: float, adapt_b0: bool,
                      adapt_deadband: bool, adapt_theta: bool):
    from ..control import ApcGains, ApcSettings

    apc = json.loads(apc_json)
    unknown = sorted(set(apc) - {"gains", "settings"})
    if unknown:
        raise ParameterError(f"scenario.apc: unknown key {unknown[0]!r}; allowed keys are gains, settings")
    for key in ("gains", "settings"):
        if not isinstance(apc.get(key, {}), dict):
            raise ParameterError(f"scenario.apc.{key} = {apc[key]!r}: expected a table")
    gains = from_dict(ApcGains, deep_merge(to_dict(ApcGains()), apc.get("gains", {})), path="apc.gains")
    base_settings = dataclasses.replace(
        ApcSettings(), dt=control_period, supply_pressure=supply_pressure,
        adapt_b0=adapt_b0, adapt_deadband=adapt_deadband, adapt_theta=adapt_theta,
    )
    settings = from_dict(ApcSettings, deep_merge(to_dict(base_settings), apc.get("settings", {})),
                         path="apc.settings")
    if not math.isclose(settings.dt, control_period, rel_tol=1e-9):
        raise ParameterError(f"apc.settings.dt = {settings.dt:g} s: the controller runs once per control period and "
                             f"integrates with it, so dt is the rig's control_period = {control_period:g} s; leave dt "
                             "out (it is set from the rig)")
    return gains, settings


#: controller-state signals recorded from the paper's controller: (name, unit, state index name)
_APC_RECORD = (
    ("b0_1", "V", "B0_1"), ("d_n1", "V", "DN_1"), ("d_p1", "V", "DP_1"),
    ("b0_2", "V", "B0_2"), ("d_n2", "V", "DN_2"), ("d_p2", "V", "DP_2"),
    ("theta_m", "kg", "TH_M"), ("theta_c", "N·s/m", "TH_C"), ("theta_k", "N/m", "TH_K"), ("theta_eta", "N", "TH_ETA"),
    ("theta_fc", "N", "TH_FC"),
    ("F_d", "N", "FD"), ("f1_d", "N", "F1_D"), ("f2_d", "N", "F2_D"),
    ("mdot_d1", "V", "MD1"), ("mdot_d2", "V", "MD2"), ("v_est", "m/s", "V_EST"), ("s", "m/s", "S"),
    ("saturated1", "-", "SAT1"), ("saturated2", "-", "SAT2"), ("fault", "-", "FAULT"),
)


@dataclass
class BuiltController:
    """A controller ready for the loop: kernel kind, arrays, what to record."""

    kind: KernelController
    obj: Any
    state: np.ndarray
    params: np.ndarray
    record: tuple[tuple[str, str, int], ...]
    description: dict

    @property
    def record_index(self) -> np.ndarray:
        """The controller-state indices the loop records, int64 (the kernels' argument)."""
        return np.array([i for _, _, i in self.record], dtype=np.int64)


def kernel_kind(controller: ControllerKind | str) -> KernelController:
    """The compiled loop kernel that runs ``controller`` (both PIDs share one)."""
    c = ControllerKind(controller)
    return {ControllerKind.APC: KernelController.APC, ControllerKind.SMC: KernelController.SMC}.get(c, KernelController.PID)


def build_controller(scenario: Scenario, rig: RigParams, calibration: Any = None) -> BuiltController:
    """The scenario's controller for ``rig``.

    Parameters
    ----------
    calibration : DeadbandCalibration, optional
        Learned deadband to load into the paper's controller (ignored by baselines,
        which do not use one).
    """
    if scenario.controller is ControllerKind.APC:
        from ..control import MODE_CHAMBER_FORCE, MODE_NET_FORCE, MODE_POSITION, AdaptiveController, ApcState

        gains, settings = _apc_parts(scenario, rig)
        ctrl = AdaptiveController(rig.controller_cylinder, gains, settings)  # its chambers include the lines
        if calibration is not None:
            ctrl.apply_calibration(calibration)
        ctrl.mode = {Mode.POSITION: MODE_POSITION, Mode.FORCE_NET: MODE_NET_FORCE,
                     Mode.FORCE_CHAMBER: MODE_CHAMBER_FORCE}[scenario.mode]
        record = tuple((name, unit, int(ApcState[idx])) for name, unit, idx in _APC_RECORD)
        desc = ctrl.describe()
        desc["calibration"] = None if calibration is None else to_dict(calibration)
        return BuiltController(KernelController.APC, ctrl, ctrl.state, ctrl.params, record, desc)
    from ..control import baselines as bl

    ctrl = bl.build_baseline(scenario.controller.value, rig, scenario.baseline)
    record = tuple((name, unit, int(idx)) for name, unit, idx in ctrl.record_signals())
    return BuiltController(kernel_kind(scenario.controller), ctrl, ctrl.state, ctrl.params, record, ctrl.describe())


def _references(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    ref = scenario.reference
    if scenario.mode is Mode.POSITION:
        return build_reference_table("position", t, position=ref)
    if scenario.mode is Mode.FORCE_NET:
        return build_reference_table("force_net", t, net_force=ref)
    rod = ref
    if scenario.rod_reference_phase != 0.0:
        if not hasattr(ref, "phase"):
            raise ParameterError("scenario.rod_reference_phase: the reference kind has no phase")
        rod = dataclasses.replace(ref, phase=ref.phase + scenario.rod_reference_phase)
    return build_reference_table("force_chamber", t, force1=ref, force2=rod)


def _initial_pressures(scenario: Scenario, rig: RigParams, ref0: np.ndarray, settings: Any) -> tuple[float, float]:
    """Start at rest at the controller's own operating point (no start-up transient to blame).

    Chamber-force mode starts at the first desired forces; the other modes at the
    controller's force split (:func:`pneuservo.control.force_split.split`) of the net
    force that holds the rod against gravity and any constant load, with the minimum
    chamber force of the paper's controller (110 N for the baselines, which have none).
    """
    from ..control.force_split import split

    c, p_atm = rig.cylinder, rig.supply.atmospheric_pressure
    a1, a2 = c.area_base, c.area_rod
    if scenario.mode is Mode.FORCE_CHAMBER:
        return ref0[Ref.F1_D] / a1, ref0[Ref.F2_D] / a2
    mech = rig.mechanics
    f_net = -(mech.total_mass * mech.gravity_along_x + mech.load_force)
    if scenario.mode is Mode.FORCE_NET:
        f_net += ref0[Ref.FN_D]
    f0 = getattr(settings, "f0", 110.0)
    eps = getattr(settings, "split_eps", 20.0)
    f1, f2, _, _ = split(f_net, 0.0, p_atm * (a1 - a2), f0, eps)
    cap = 0.97 * rig.supply.pressure
    return min(f1 / a1, cap), min(f2 / a2, cap)


@dataclass
class RunSetup:
    """Everything assembled for one run (inspectable before running)."""

    scenario: Scenario
    rig: RigParams
    t: np.ndarray
    arrays: LoopArrays
    controller: BuiltController


@dataclass
class _RunTemplate:
    """What every run of one scenario (bar its seed), calibration and base rig starts from.

    A batch prepares many runs that differ only in their noise seed (or share a rig and
    a reference): :func:`_template` builds this once, and each run copies what it
    changes (plant and sensor state, valve parameters under wear, controller state) and
    draws its own noise (:func:`_instantiate`). The arrays here are never written.
    """

    rig: RigParams
    t: np.ndarray
    arrays: LoopArrays  # noise: None
    controller: BuiltController
    noise_std: np.ndarray


# Run templates are memoised in CACHES.templates (a batch of one scenario over many seeds
# builds it once); each is counted with the tables it holds (shared with CACHES.tables and
# other templates, so the bound is conservative), so that the two memos together keep at most
# 128 MB alive.
#: scenario fields that do not change what a run computes (the seed is drawn per run)
_NOT_IN_TEMPLATE = ("seed", "name", "description", "paper_figure", "metrics_start")


def _scenario_key(scenario: Scenario) -> str:
    """What of ``scenario`` a run's template depends on, as text (every field but those of
    :data:`_NOT_IN_TEMPLATE`)."""
    from .scenario import scenario_to_dict

    sc = scenario_to_dict(scenario)
    for name in _NOT_IN_TEMPLATE:
        sc.pop(name, None)
    return json.dumps(sc, sort_keys=True, default=repr)


def _template_key(scenario: Scenario, calibration: Any, rig_base: RigParams | None,
                  scenario_key: str | None = None) -> tuple:
    cal = None if calibration is None else json.dumps(to_dict(calibration), sort_keys=True, default=repr)
    return scenario_key or _scenario_key(scenario), cal, rig_base


def _template(scenario: Scenario, calibration: Any = None, rig_base: RigParams | None = None,
              scenario_key: str | None = None) -> _RunTemplate:
    """The memoised :class:`_RunTemplate` of ``scenario`` (every check of a run's assembly runs
    the first time; a run's memory is checked every time)."""
    key = _template_key(scenario, calibration, rig_base, scenario_key)
    tpl = CACHES.templates.get(key)
    if tpl is None:
        tpl = _build_template(scenario, calibration, rig_base)
        a = tpl.arrays
        CACHES.templates.put(key, tpl, 16384 + a.plant_p.nbytes + tpl.controller.params.nbytes + tpl.t.nbytes
                       + a.ref.nbytes + a.dist.nbytes)
    else:
        period = tpl.arrays.period
        check_run_memory(tpl.arrays.n_samples, f"scenario {scenario.name!r} ({scenario.duration:g} s at {period:g} s per sample)")
    return tpl


def _build_template(scenario: Scenario, calibration: Any, rig_base: RigParams | None) -> _RunTemplate:
    rig_params = build_rig(scenario, rig_base)
    rig = Rig(rig_params)
    period = rig_params.control_period
    n = int(round(scenario.duration / period))
    if n < 2:
        raise ParameterError(f"Scenario.duration = {scenario.duration!r} s: must cover at least two control "
                             f"samples ({2 * period:g} s at control_period = {period:g} s)")
    check_run_memory(n, f"scenario {scenario.name!r} ({scenario.duration:g} s at {period:g} s per sample)")
    t, ref, dist = _tables(scenario, rig_params, n, period)
    ctrl = build_controller(scenario, rig_params, calibration)
    p1, p2 = _initial_pressures(scenario, rig_params, ref[0], getattr(ctrl.obj, "settings", None))
    x0_pos = None
    if scenario.mode is Mode.POSITION and not rig_params.mechanics.blocked:
        x0_pos = float(np.clip(ref[0, Ref.X_D], 0.0, rig_params.cylinder.stroke))
    x = rig.initial_state(position=x0_pos, p1=p1, p2=p2)
    sp = rig.sp
    sstate = new_sensor_state()
    sensors_init(x, sp, 0.0, sstate)
    drift_idx = np.array([[RigParam.VALVE1 + ValveParam.OVL_NEG, RigParam.VALVE1 + ValveParam.OVL_POS],
                          [RigParam.VALVE2 + ValveParam.OVL_NEG, RigParam.VALVE2 + ValveParam.OVL_POS]], dtype=np.int64)
    plant_p = rig.p.copy()
    drift_base = plant_p[drift_idx]
    arrays = LoopArrays(period, rig.n_sub, rig.h, x, plant_p, sp, sstate, ref, dist, None,  # type: ignore[arg-type]
                        drift_idx, drift_base, scenario.computation_delay, line_delay=rig_params.line_delay_periods,
                        droop=rig_params.supply.droop, droop_decay=rig_params.droop_decay)
    return _RunTemplate(rig_params, t, arrays, ctrl, rig_params.sensors.noise_std())


# Time, reference and disturbance tables are memoised in CACHES.tables (shared by the templates
# of runs that differ in their controller or rig but not in their reference, or not in their
# disturbances and supply).


def _tables(scenario: Scenario, rig: RigParams, n: int, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sample times (s), reference table and disturbance table of ``scenario`` on ``rig``
    for ``n`` samples of ``period`` s, each built once (never to be written)."""
    t_key = ("t", n, period)
    t = CACHES.tables.get(t_key)
    if t is None:
        t = np.arange(n) * period
        CACHES.tables.put(t_key, t, t.nbytes)
    ref_dict = {"kind": scenario.reference.kind, **to_dict(scenario.reference)}
    ref_key = ("ref", t_key, scenario.mode.value, scenario.rod_reference_phase,
               json.dumps(ref_dict, sort_keys=True, default=repr))
    ref = CACHES.tables.get(ref_key)
    if ref is None:
        ref = _references(scenario, t)
        CACHES.tables.put(ref_key, ref, ref.nbytes)
    dists = [{"kind": d.kind, **to_dict(d)} for d in scenario.disturbances]
    dist_key = ("dist", t_key, json.dumps([dists, to_dict(rig.supply)], sort_keys=True, default=repr))
    dist = CACHES.tables.get(dist_key)
    if dist is None:
        dist = build_disturbance_table(t, scenario.disturbances, rig.supply.pressure)
        if rig.supply.ripple_amplitude > 0:
            from ..plant.rig_params import supply_pressure_series

            dist[:, DistColumn.P_SUPPLY] += supply_pressure_series(rig.supply, t) - rig.supply.pressure
        CACHES.tables.put(dist_key, dist, dist.nbytes)
    return t, ref, dist


def _instantiate(tpl: _RunTemplate, scenario: Scenario, own_tables: bool, draw: bool = True) -> RunSetup:
    """A :class:`RunSetup` of ``tpl``: its own copies of what a run writes, its own noise
    (``draw=False``: drawn later, :func:`draw_noise`); ``own_tables`` copies the time,
    reference and disturbance tables and the controller's packed parameters too (else they are
    the template's, not to be written: a batch's runs never write them)."""
    a, c = tpl.arrays, tpl.controller
    state = c.state.copy()
    obj = c.obj.clone(state)
    params = c.params
    if own_tables and hasattr(obj, "params"):  # a caller may change its setup's parameters before running
        params = obj.params = c.params.copy()
    ctrl = BuiltController(c.kind, obj, state, params, c.record,
                           copy.deepcopy(c.description) if own_tables else c.description)
    arrays = dataclasses.replace(
        a, x=a.x.copy(), plant_p=a.plant_p.copy(), sstate=a.sstate.copy(),
        ref=a.ref.copy() if own_tables else a.ref, dist=a.dist.copy() if own_tables else a.dist,
        sensor_p=a.sensor_p.copy() if own_tables else a.sensor_p, drift_base=a.drift_base.copy(),
        drift_idx=a.drift_idx.copy() if own_tables else a.drift_idx)
    setup = RunSetup(scenario, tpl.rig, tpl.t.copy() if own_tables else tpl.t, arrays, ctrl)
    if draw:
        draw_noise(setup)
    return setup


def _prepare_batch_run(scenario: Scenario, calibration: Any = None, rig_base: RigParams | None = None) -> RunSetup:
    """A batch's set-up of ``scenario``: the time, reference and disturbance tables are shared with the
    other runs of the same scenario (read-only), and the noise is not drawn yet (:func:`draw_noise`,
    into the block's memory)."""
    return _instantiate(_template(scenario, calibration, rig_base), scenario, own_tables=False, draw=False)


def result_from_record(setup: RunSetup, rec: np.ndarray) -> SimResult:
    """Name and unit every column of a record table; add references and chamber forces.

    The signals are computed when first read (:class:`~pneuservo.sim.result.LazySignals`:
    a batch's metrics read a few of them), as is the metadata; ``rec`` must stay unchanged
    while the result is in use.
    """
    c = setup.controller
    return result_from_parts(setup.scenario, setup.rig, setup.t, setup.arrays.ref, c.record, c.description, rec)


def run_setup(setup: RunSetup, progress: Callable[[int], Any] | None = None,
              python_controller: Any = None) -> SimResult:
    """Run an assembled :class:`RunSetup` (its arrays and controller state advance in place).

    Raises
    ------
    SimulationError
        The plant state became non-finite (the run stops there; the message names the
        time and the likely cause).
    """
    if setup.arrays.noise is None:  # a batch's setup (noise drawn later, into a block's memory) run alone
        draw_noise(setup)
    if python_controller is not None:
        rec, failed = run_python_controller(setup.arrays, python_controller, progress=progress)
        setup.controller = dataclasses.replace(setup.controller, record=())
    else:
        ctrl = setup.controller
        rec, failed = run_kernel_loop(setup.arrays, ctrl.kind, ctrl.state, ctrl.params, ctrl.record_index,
                                      progress=progress)
    if failed >= 0:
        raise_divergence(setup, rec, failed)
    return result_from_record(setup, rec)


def raise_divergence(setup: RunSetup, rec: np.ndarray, failed: int) -> None:
    """Raise the :class:`~pneuservo.sim.guards.SimulationError` of a run whose plant state is
    non-finite from sample ``failed`` on (``rec``: its record table, valid before that sample)."""
    from .guards import SimulationError, divergence_message

    last = None
    if failed > 0:
        row = rec[failed - 1]
        last = np.zeros(len(setup.arrays.x))
        for col, state in ((RecordColumn.X, RigState.X), (RecordColumn.V, RigState.V), (RecordColumn.P1, RigState.P1),
                           (RecordColumn.P2, RigState.P2)):
            last[state] = row[col]
    where = f"scenario {setup.scenario.name!r}: "
    raise SimulationError(where + divergence_message(setup.rig, failed * setup.arrays.period, last, setup.arrays.x))


def _private_setup(scenario: Scenario, calibration: Any, rig_base: RigParams | None,
                   scenario_key: str | None = None) -> RunSetup:
    """The setup of a run whose setup the caller never sees (:func:`pneuservo.sim.execute.simulate`): the
    scenario's tables are shared, not copied; only the time array reaches the result, so it
    is the run's own."""
    setup = _instantiate(_template(scenario, calibration, rig_base, scenario_key), scenario, own_tables=False,
                         draw=False)
    setup.t = setup.t.copy()
    return setup


def check_scenario(scenario: Scenario, rig_base: RigParams | None = None) -> RigParams:
    """Everything about ``scenario`` that can be checked without running it, checked now (before
    a deadband-learning run or any output): its rig, its controller's gains and settings, its
    reference. Returns the rig.

    Raises
    ------
    ParameterError
        Naming the field and the allowed range.
    """
    return _check_scenario(scenario, rig_base)


# CACHES.checked: (scenario key, base rig) → rig of the scenarios checked (a repeated run checks nothing new)


def _check_scenario(scenario: Scenario, rig_base: RigParams | None, scenario_key: str | None = None) -> RigParams:
    key = (scenario_key or _scenario_key(scenario), rig_base)
    rig = CACHES.checked.get(key)
    if rig is None:
        rig = _checked_rig(scenario, rig_base)
        CACHES.checked.put(key, rig, 4096)
    return rig


def _checked_rig(scenario: Scenario, rig_base: RigParams | None) -> RigParams:
    rig = build_rig(scenario, rig_base)
    if scenario.controller is ControllerKind.APC:
        from ..control import pack_params

        gains, settings = _apc_parts(scenario, rig)
        pack_params(rig.controller_cylinder, gains, settings)
        if scenario.baseline:  # unused by the paper's controller, but a typo or a bad value is still the user's to see
            _check_baseline_table_of_any(scenario.baseline)
    else:
        from ..control.baselines import BASELINE_GAINS

        from_dict(BASELINE_GAINS[scenario.controller.value], dict(scenario.baseline), path="baseline")
        if scenario.apc:  # unused by a baseline's run, but a typo or a bad value in it is still the user's to see
            _apc_parts(scenario, rig)
    _references(scenario, np.arange(2) * rig.control_period)
    if scenario.mode is Mode.POSITION:
        _check_position_reference(scenario, rig)
    else:
        _check_force_reference(scenario, rig)
    return rig


def _check_baseline_table_of_any(table: dict) -> None:
    """A scenario's ``baseline`` table when its controller is not a baseline: valid for at least one baseline's
    gains (it is theirs when the scenario runs with one), else the ParameterError of each."""
    from ..control.baselines import BASELINE_GAINS

    errors: dict[str, list[str]] = {}  # message → the baselines refusing with it
    for kind, gains_class in BASELINE_GAINS.items():
        try:
            from_dict(gains_class, dict(table), path="baseline")
            return
        except ParameterError as exc:
            errors.setdefault(str(exc), []).append(kind)
    said = "; ".join(f"{' and '.join(kinds)}: {message}" for message, kinds in errors.items())
    raise ParameterError(f"the scenario's baseline table fits no baseline controller ({said})")


#: samples of a position reference evaluated at once by :func:`_reference_span`
_REFERENCE_CHUNK = 1 << 16


@functools.lru_cache(maxsize=256)
def _reference_span(reference: Any, n: int, period: float) -> tuple[float, float]:
    """Lowest and highest value of ``reference`` at the ``n`` control samples ``k · period`` (s), in chunks."""
    lo, hi = math.inf, -math.inf
    for k0 in range(0, n, _REFERENCE_CHUNK):
        x_d = reference.sample(np.arange(k0, min(k0 + _REFERENCE_CHUNK, n)) * period)[0]
        lo, hi = min(lo, float(np.min(x_d))), max(hi, float(np.max(x_d)))
    return lo, hi


def _reference_fields(reference: Any) -> str:
    """What to set to move ``reference``, for a message: its offset and amplitude, its value or its values."""
    if hasattr(reference, "amplitude"):
        return "set reference.offset and reference.amplitude"
    if hasattr(reference, "time"):  # a table
        return "set reference.value (the table's values)"
    return "set reference.value"


def _check_position_reference(scenario: Scenario, rig: RigParams) -> None:
    """Refuse a position reference that leaves the rig's stroke [0, stroke] (m) anywhere in the run: it would
    drive the rod into an end stop (on a real rig too). Evaluated at every control sample, in chunks."""
    period, stroke = rig.control_period, rig.cylinder.stroke
    n = int(round(scenario.duration / period))  # the run's samples (_build_template)
    # a run too long for the memory is refused at once, not after seconds of evaluating its reference
    check_run_memory(n, f"scenario {scenario.name!r} ({scenario.duration:g} s at {period:g} s per sample)")
    try:  # the trials of a study share their reference: its span once (a table reference is not hashable)
        lo, hi = _reference_span(scenario.reference, n, period)
    except TypeError:
        lo, hi = _reference_span.__wrapped__(scenario.reference, n, period)
    tol = 1e-9 * stroke
    if lo < -tol or hi > stroke + tol:
        raise ParameterError(f"reference: the position reference spans {1e3 * lo:.4g} … {1e3 * hi:.4g} mm, outside "
                             f"the rig's stroke [0, {1e3 * stroke:g}] mm (it would drive the rod into an end stop); "
                             f"{_reference_fields(scenario.reference)} so that it stays inside")


def _check_force_reference(scenario: Scenario, rig: RigParams) -> None:
    """Refuse a chamber-force reference (mode force_chamber) that is negative anywhere in the run, N: an
    absolute force p·a needs a negative pressure (the run starts from the pressures its reference asks for,
    and would fail there). A force above what the supply makes is not refused: the valves saturate, as on a rig."""
    if scenario.mode is not Mode.FORCE_CHAMBER:
        return
    period = rig.control_period
    n = int(round(scenario.duration / period))
    check_run_memory(n, f"scenario {scenario.name!r} ({scenario.duration:g} s at {period:g} s per sample)")
    try:
        lo, hi = _reference_span(scenario.reference, n, period)
    except TypeError:
        lo, hi = _reference_span.__wrapped__(scenario.reference, n, period)
    if lo < 0.0:
        raise ParameterError(f"reference: the force_chamber reference spans {lo:.4g} … {hi:.4g} N; a chamber's "
                             f"absolute force p·a is never negative; {_reference_fields(scenario.reference)} so that "
                             "it stays above 0")


def learned_calibration(setup: RunSetup):
    """The deadband a finished learning run (:func:`pneuservo.sim.plan.prepare_learning`) ends with."""
    from ..control.calibration import calibration_from_controller

    return calibration_from_controller(setup.controller.obj, note=f"learned by scenario {setup.scenario.name!r}")
