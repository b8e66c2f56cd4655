"""Cost per control period of the FMU paths (docs/fmi.md): the exported controller and rig FMUs through fmpy.

:func:`bench_fmi` exports the controller (paper's, with a learned deadband) and the rig of the
1 Hz position scenario, then times, per control period and as the best of a few repeats:

* ``fmi_controller_period``: one period of the controller FMU from fmpy (set ``x``, ``p1``, ``p2``,
  get ``u1``, ``u2``, ``doStep``), against ``AdaptiveController.step`` called from Python;
* ``fmi_rig_period``: one period of the rig FMU (set ``u1``, ``u2``, ``doStep``, get ``x``, ``p1``,
  ``p2``), against the same plant in process (``SimPlant.sample`` + ``apply``, the ``sim`` backend's);
* ``fmi_cosim_period``: one period of the loop closed between both FMUs (:func:`pneuservo.fmi.cosim.cosimulate`:
  a run of n periods less one of n / 5, so the instantiation and checks are apart), with its real-time
  factor and that start-up;
* ``fmi_backend_period``: one period of the runtime's ``fmu`` backend on the rig FMU (``read`` + ``write``),
  the plant side of ``run --io`` on an FMU (the controller's step comes on top).

The figures are returned as dicts with the fields of :class:`pneuservo.bench.report.Measurement`
(no targets: the cost is pythonfmu's and fmpy's calls, reported against the in-process paths).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

__all__ = ["bench_fmi"]


def _best(fn: Callable[[], float], repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def bench_fmi(quick: bool = False, say: Callable[[str], Any] | None = None) -> list[dict[str, Any]]:
    """The FMU paths' cost per control period (see the module docstring); ``quick``: short loops."""
    import numpy as np

    from ..fmi.cosim import cosimulate
    from ..fmi.export import export_controller, export_rig
    from ..rt.backends.fmu import FmuBackend, FmuSlave
    from ..rt.config import BackendName, FmuIo, IoConfig
    from ..rt.io import RunContext
    from ..rt.simplant import SimPlant
    from ..sim.execute import simulate
    from ..sim.instance import instantiate
    from ..sim.own_loop import controller_from_files
    from ..sim.plan import prepare, prepare_learning
    from ..sim.scenario import Calibration, builtin_scenario

    say = say or (lambda name: None)
    n = 500 if quick else 10000
    repeats = 1 if quick else 3
    duration = n * 1e-3
    sc = builtin_scenario("position_adaptive").replace(duration=duration, metrics_start=duration / 2,
                                                       calibration=Calibration.NONE)
    say("FMU paths: exporting the controller and rig FMUs")
    cal = simulate(prepare_learning()).final.calibration
    with tempfile.TemporaryDirectory(prefix="pneuservo_bench_fmi_") as tmp:
        folder = Path(tmp)
        apc = export_controller(folder / "apc.fmu", calibration=cal, scenario=sc)
        rig = export_rig(folder / "rig.fmu", scenario=sc)
        # a measurement trace to feed the controller: the simulator's own run
        setup = instantiate(prepare(sc, calibration=cal))
        meas = np.empty((n, 3))
        plant = SimPlant(setup)
        for k in range(n):
            m = plant.sample()
            meas[k] = m[1], m[2], m[3]
            plant.apply(5.0, 5.0)

        say("FMU paths: controller step in process and as an FMU")
        ctrl = controller_from_files(calibration=cal)
        ref = setup.arrays.ref

        def python_controller() -> float:
            c = ctrl.clone(ctrl.state.copy())
            t0 = time.perf_counter()
            for k in range(n):
                c.step(k * 1e-3, meas[k, 0], meas[k, 1], meas[k, 2], ref[k, 0], ref[k, 1], ref[k, 2])
            return (time.perf_counter() - t0) / n

        def fmu_controller() -> float:
            s = FmuSlave(apc, ["x", "p1", "p2"], ["u1", "u2"])
            s.start(0.0, duration)
            inp = s.inputs
            t0 = time.perf_counter()
            for k in range(n):
                inp[0], inp[1], inp[2] = meas[k]
                s.set_inputs()
                s.get_outputs()
                s.do_step(k * 1e-3, 1e-3)
            dt = (time.perf_counter() - t0) / n
            s.close()
            return dt

        t_ctrl_py = _best(python_controller, repeats)
        t_ctrl_fmu = _best(fmu_controller, repeats)

        say("FMU paths: rig period in process and as an FMU")

        def python_rig() -> float:
            p = SimPlant(instantiate(prepare(sc, calibration=cal)))
            t0 = time.perf_counter()
            for _ in range(n):
                p.sample()
                p.apply(5.2, 4.8)
            return (time.perf_counter() - t0) / n

        def fmu_rig() -> float:
            s = FmuSlave(rig, ["u1", "u2"], ["x", "p1", "p2"])
            s.start(0.0, duration)
            inp = s.inputs
            t0 = time.perf_counter()
            for k in range(n):
                inp[0], inp[1] = 5.2, 4.8
                s.set_inputs()
                s.do_step(k * 1e-3, 1e-3)
                s.get_outputs()
            dt = (time.perf_counter() - t0) / n
            s.close()
            return dt

        t_rig_py = _best(python_rig, repeats)
        t_rig_fmu = _best(fmu_rig, repeats)

        say("FMU paths: both FMUs in one loop, and the fmu backend")

        def cosim(periods: int) -> float:
            t0 = time.perf_counter()
            cosimulate(apc, rig, periods * 1e-3)
            return time.perf_counter() - t0

        # the marginal cost of a period: the whole run of n periods less that of n / 5 (instantiation, checks),
        # after a first run that loads what the first instances of the process load
        cosim(10)
        t_long, t_short = _best(lambda: cosim(n), repeats), _best(lambda: cosim(n // 5), repeats)
        t_cosim = (t_long - t_short) / (n - n // 5)
        t_cosim_start = max(t_long - n * t_cosim, 0.0)
        cfg = IoConfig(backend=BackendName.FMU, fmu=FmuIo(path=str(rig)))

        def backend() -> float:
            b = FmuBackend(cfg, RunContext(instantiate(prepare(sc, calibration=cal))))
            b.open()
            b.start(1e-3)
            t0 = time.perf_counter()
            for k in range(n):
                b.read(k)
                b.write(5.2, 4.8)
            dt = (time.perf_counter() - t0) / n
            b.close()
            return dt

        t_backend = _best(backend, repeats)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    common = {"periods": n, "repeats": repeats, "load_average_1min": load}
    figures = [
        ("fmi_controller_period", 1e6 * t_ctrl_fmu, "µs",
         "one period of the controller FMU from fmpy (set x, p1, p2; get u1, u2; doStep)",
         {"in_process_step_us": 1e6 * t_ctrl_py, "ratio_to_in_process": t_ctrl_fmu / t_ctrl_py}),
        ("fmi_rig_period", 1e6 * t_rig_fmu, "µs",
         "one period of the rig FMU from fmpy (set u1, u2; doStep; get x, p1, p2)",
         {"in_process_period_us": 1e6 * t_rig_py, "ratio_to_in_process": t_rig_fmu / t_rig_py}),
        ("fmi_cosim_period", 1e6 * t_cosim, "µs",
         "one period of the loop closed between the controller and rig FMUs (cosimulate; start-up apart)",
         {"real_time_factor": 1e-3 / t_cosim, "start_up_s": t_cosim_start}),
        ("fmi_backend_period", 1e6 * t_backend, "µs",
         "one period of the runtime's fmu backend on the rig FMU (read + write; the controller step on top)",
         {"sim_backend_plant_period_us": 1e6 * t_rig_py}),
    ]
    return [{"name": name, "value": value, "unit": unit, "description": description, "target": None,
             "direction": "", "details": {**common, **more}} for name, value, unit, description, more in figures]
