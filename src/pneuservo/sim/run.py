"""Run a :class:`~pneuservo.sim.scenario.Scenario`: build rig, references, controller; loop; wrap.

:func:`run_scenario` is the one entry point the CLI, the experiments and the batch
runner use. It assembles the rig from the default rig plus the scenario's overrides,
fills the per-sample reference, disturbance and noise tables (noise from the scenario's
seed), builds the controller (the paper's, with a deadband calibration if given, or a
baseline), runs the compiled closed loop (or a Python controller through the same
per-sample plant kernels) and returns a :class:`~pneuservo.sim.result.SimResult`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .. import __version__
from ..layouts import Ref, RigState
from ..params import ParameterError, deep_merge, from_dict, to_dict
from ..plant.cylinder import atmospheric_force, net_force
from ..plant.rig import Rig
from ..plant.rig_params import RigParam, RigParams, default_rig
from ..plant.sensors import draw_sensor_noise, new_sensor_state, sensors_init
from ..plant.valve import ValveParam
from .closed_loop import (
    N_COL,
    PLANT_COLUMNS,
    KernelController,
    LoopArrays,
    RecordColumn,
    run_kernel_loop,
    run_python_controller,
)
from .disturbances import DistColumn, SensorNoise, build_disturbance_table
from .guards import check_run_memory
from .references import build_reference_table
from .result import SimResult
from .scenario import Calibration, ControllerKind, Mode, Scenario

__all__ = ["run_scenario", "run_setup", "learn_deadband", "prepare_learning", "learned_calibration",
           "needs_own_learning", "resolve_calibration", "build_rig", "build_controller", "RunSetup", "prepare_run",
           "result_from_record", "raise_divergence", "check_scenario"]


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
# results are memoised on hashable keys (the changes as JSON text).
@functools.lru_cache(maxsize=256)
def _merged_rig(base: RigParams, changes_json: str) -> RigParams:
    data = to_dict(base)
    for change in json.loads(changes_json):
        data = deep_merge(data, change)
    return from_dict(RigParams, data, path="rig")


def _apc_parts(scenario: Scenario, rig: RigParams):
    return _apc_parts_cached(json.dumps(scenario.apc, sort_keys=True, default=repr), rig.control_period,
                             rig.supply.pressure, scenario.adapt_b0, scenario.adapt_deadband, scenario.adapt_theta)


@functools.lru_cache(maxsize=256)
def _apc_parts_cached(apc_json: str, control_period: float, supply_pressure: float, adapt_b0: bool,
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
    return gains, settings


#: controller-state signals recorded from the paper's controller: (name, unit, state index name)
_APC_RECORD = (
    ("b0_1", "V", "B0_1"), ("d_n1", "V", "DN_1"), ("d_p1", "V", "DP_1"),
    ("b0_2", "V", "B0_2"), ("d_n2", "V", "DN_2"), ("d_p2", "V", "DP_2"),
    ("theta_m", "kg", "TH_M"), ("theta_c", "N·s/m", "TH_C"), ("theta_k", "N/m", "TH_K"), ("theta_eta", "N", "TH_ETA"),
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
        ctrl = AdaptiveController(rig.cylinder, gains, settings)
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
    kind = KernelController.SMC if scenario.controller is ControllerKind.SMC else KernelController.PID
    return BuiltController(kind, ctrl, ctrl.state, ctrl.params, record, ctrl.describe())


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


def prepare_run(scenario: Scenario, calibration: Any = None, rig_base: RigParams | None = None) -> RunSetup:
    """Assemble rig, tables, initial state and controller for ``scenario``."""
    rig_params = build_rig(scenario, rig_base)
    rig = Rig(rig_params)
    period = rig_params.control_period
    n = int(round(scenario.duration / period))
    if n < 2:
        raise ParameterError(f"Scenario.duration = {scenario.duration!r} s: must cover at least two control "
                             f"samples ({2 * period:g} s at control_period = {period:g} s)")
    check_run_memory(n, f"scenario {scenario.name!r} ({scenario.duration:g} s at {period:g} s per sample)")
    t = np.arange(n) * period
    ref = _references(scenario, t)
    dist = build_disturbance_table(t, scenario.disturbances, rig_params.supply.pressure)
    if rig_params.supply.ripple_amplitude > 0:
        from ..plant.rig_params import supply_pressure_series

        dist[:, DistColumn.P_SUPPLY] += supply_pressure_series(rig_params.supply, t) - rig_params.supply.pressure
    rng = np.random.default_rng(scenario.seed)
    noise = draw_sensor_noise(rng, rig_params.sensors, n)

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
    arrays = LoopArrays(period, rig.n_sub, rig.h, x, plant_p, sp, sstate, ref, dist, noise,
                        drift_idx, drift_base, scenario.computation_delay)
    return RunSetup(scenario, rig_params, t, arrays, ctrl)


def _rig_dict(rig: RigParams) -> dict:
    """``to_dict(rig)`` for result metadata: memoised per rig (as JSON), a fresh copy each time."""
    return json.loads(_rig_json(rig))


@functools.lru_cache(maxsize=256)
def _rig_json(rig: RigParams) -> str:
    return json.dumps(to_dict(rig))


def result_from_record(setup: RunSetup, rec: np.ndarray) -> SimResult:
    """Name and unit every column of a record table; add references and chamber forces."""
    from .scenario import scenario_to_dict

    sc, rig, ctrl = setup.scenario, setup.rig, setup.controller
    a1, a2 = rig.cylinder.area_base, rig.cylinder.area_rod
    signals: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for j, (name, unit) in enumerate(PLANT_COLUMNS):
        signals[name], units[name] = rec[:, j], unit
    for j, (name, unit, _) in enumerate(ctrl.record):
        signals[name], units[name] = rec[:, N_COL + j], unit
    ref = setup.arrays.ref
    if sc.mode is Mode.POSITION:
        for name, col, unit in (("x_d", Ref.X_D, "m"), ("v_d", Ref.V_D, "m/s"), ("a_d", Ref.A_D, "m/s²")):
            signals[name], units[name] = ref[:, col].copy(), unit
        signals["e_x"], units["e_x"] = signals["x"] - signals["x_d"], "m"
    elif sc.mode is Mode.FORCE_CHAMBER and "f1_d" not in signals:
        signals["f1_d"], units["f1_d"] = ref[:, Ref.F1_D].copy(), "N"
        signals["f2_d"], units["f2_d"] = ref[:, Ref.F2_D].copy(), "N"
    elif sc.mode is Mode.FORCE_NET:
        signals["FN_ref"], units["FN_ref"] = ref[:, Ref.FN_D].copy(), "N"
    signals["f1"], units["f1"] = signals["p1"] * a1, "N"
    signals["f2"], units["f2"] = signals["p2"] * a2, "N"
    signals["F"] = net_force(signals["f1"], signals["f2"], atmospheric_force(a1, a2, rig.supply.atmospheric_pressure))
    units["F"] = "N"
    if "f1_d" in signals:
        signals["f1_err"], units["f1_err"] = signals["f1"] - signals["f1_d"], "N"
        signals["f2_err"], units["f2_err"] = signals["f2"] - signals["f2_d"], "N"
    meta = {
        "pneuservo_version": __version__,
        "scenario": scenario_to_dict(sc),
        "rig": _rig_dict(rig),
        "controller": ctrl.description,
        "mode": sc.mode.value,
        "title": f"{sc.name} — {sc.controller.value}" + (f" (paper {sc.paper_figure})" if sc.paper_figure else ""),
    }
    return SimResult(setup.t, signals, units, meta)


def run_setup(setup: RunSetup, progress: Callable[[int], Any] | None = None,
              python_controller: Any = None) -> SimResult:
    """Run an assembled :class:`RunSetup` (its arrays and controller state advance in place).

    Raises
    ------
    SimulationError
        The plant state became non-finite (the run stops there; the message names the
        time and the likely cause).
    """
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


def run_scenario(scenario: Scenario, calibration: Any = None, progress: Callable[[int], Any] | None = None,
                 python_controller: Any = None, rig_base: RigParams | None = None) -> SimResult:
    """Run one scenario and return its result.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    calibration : DeadbandCalibration, optional
        Deadband for the paper's controller. If omitted and ``scenario.calibration`` is
        ``"learn"``, the deadband-learning calibration runs first; ``"file"`` loads
        ``scenario.calibration_file``.
    progress : callable, optional
        Called with the number of control samples completed, after each chunk.
    python_controller : object, optional
        A controller written in Python (``step_array(meas, ref, out)``), run instead of
        the scenario's controller through the same plant kernels (slower).
    rig_base : RigParams, optional
        Rig to start from instead of the default rig (the scenario's overrides apply on top).
    """
    check_scenario(scenario, rig_base)
    calibration = resolve_calibration(scenario, calibration)
    if needs_own_learning(scenario, calibration):
        calibration, _ = learn_deadband(rig_base=build_rig(scenario, rig_base), progress=progress)
    setup = prepare_run(scenario, calibration, rig_base)
    return run_setup(setup, progress, python_controller)


def check_scenario(scenario: Scenario, rig_base: RigParams | None = None) -> RigParams:
    """Everything about ``scenario`` that can be checked without running it, checked now (before
    a deadband-learning run or any output): its rig, its controller's gains and settings, its
    reference. Returns the rig.

    Raises
    ------
    ParameterError
        Naming the field and the allowed range.
    """
    rig = build_rig(scenario, rig_base)
    if scenario.controller is ControllerKind.APC:
        from ..control import pack_params

        gains, settings = _apc_parts(scenario, rig)
        pack_params(rig.cylinder, gains, settings)
    else:
        from ..control.baselines import BASELINE_GAINS

        from_dict(BASELINE_GAINS[scenario.controller.value], dict(scenario.baseline), path="baseline")
    _references(scenario, np.arange(2) * rig.control_period)
    return rig


def needs_own_learning(scenario: Scenario, calibration: Any = None) -> bool:
    """Whether a run of ``scenario`` given ``calibration`` first learns its own deadband
    (the paper's controller with ``calibration = "learn"`` and none given)."""
    return (calibration is None and scenario.controller is ControllerKind.APC
            and scenario.calibration is Calibration.LEARN)


def resolve_calibration(scenario: Scenario, calibration: Any = None) -> Any:
    """The given calibration, else the scenario's calibration file (``calibration =
    "file"``, paper's controller), else None (see :func:`needs_own_learning`)."""
    if calibration is None and scenario.controller is ControllerKind.APC and scenario.calibration is Calibration.FILE:
        from ..control.calibration import load_calibration

        return load_calibration(scenario.calibration_file)
    return calibration


def learn_deadband(rig_base: RigParams | None = None, scenario: Scenario | None = None,
                   progress: Callable[[int], Any] | None = None):
    """Run the deadband-learning calibration (paper §4.1, Fig. 4).

    The calibration is the built-in ``deadband_learning`` scenario unless another is
    given. With ``rig_base`` (the rig to calibrate) its valves, supply and sensors are
    kept, and the rod is blocked horizontally as in the paper.

    Returns
    -------
    (DeadbandCalibration, SimResult)
        The deadband at the end of the run (the final 1 Hz segment, as the paper
        chooses) and the learning run itself.
    """
    setup = prepare_learning(rig_base, scenario)
    result = run_setup(setup, progress)
    return learned_calibration(setup), result


def prepare_learning(rig_base: RigParams | None = None, scenario: Scenario | None = None) -> RunSetup:
    """The :class:`RunSetup` of :func:`learn_deadband` (run it, then :func:`learned_calibration`)."""
    from ..plant.mechanics import Orientation
    from .scenario import builtin_scenario

    sc = builtin_scenario("deadband_learning") if scenario is None else scenario
    base = rig_base
    if base is not None:
        base = dataclasses.replace(base, mechanics=dataclasses.replace(
            base.mechanics, blocked=True, orientation=Orientation.HORIZONTAL, payload_mass=0.0))
    return prepare_run(sc, None, base)


def learned_calibration(setup: RunSetup):
    """The deadband a finished learning run (:func:`prepare_learning`) ends with."""
    from ..control.calibration import calibration_from_controller

    return calibration_from_controller(setup.controller.obj, note=f"learned by scenario {setup.scenario.name!r}")
