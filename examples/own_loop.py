"""A hand-written 1 kHz loop: the paper's controller, built from the workflow's files, driving a rig sample by sample.

This is the shape of a real-time loop on hardware: read the sensors, call
``ctrl.step`` once, write the two valve voltages. The controller comes from the files
the workflow writes (``controller_from_files``: the rig, the gains of ``pneuservo tune``,
the calibration of ``pneuservo calibrate``), so it is the controller ``pneuservo run``
would use. Here the "hardware" is pneuservo's own plant model (``Rig.step`` advances it by
one control period), so the example runs anywhere. Run: ``python examples/own_loop.py``.
"""

import math
import tempfile
from pathlib import Path

import numpy as np

from pneuservo import prepare_learning, run
from pneuservo.control import save_calibration
from pneuservo.layouts import RigState
from pneuservo.plant import Rig, default_rig
from pneuservo.rt import IoConfig, RunOutput, controller_from_files


def main(duration: float = 3.0) -> float:
    rig_params = default_rig()
    rig = Rig(rig_params)
    with tempfile.TemporaryDirectory() as folder:
        # 1. calibrate (paper §4.1): the deadband learning on the rod clamped at mid-stroke, here on the simulated
        #    rig; on hardware: `pneuservo calibrate --io io.toml --out deadband.toml`
        report = run(prepare_learning().replace(io=IoConfig()), out=RunOutput(install_signals=False))
        calibration = save_calibration(report.calibration, Path(folder) / "deadband.toml")
        # 2. the controller of `pneuservo run --calibration deadband.toml`: deadband applied and frozen, b0 and
        #    Θ adapting; with your rig and tuned gains: controller_from_files("rig.toml", "gains.toml", ...)
        ctrl = controller_from_files(rig=None, gains=None, calibration=calibration)

    x = rig.initial_state(position=0.0254, p1=2.1e5, p2=2.1e5)
    period = rig_params.control_period
    errors = []
    for k in range(int(duration / period)):
        t = k * period
        x_d = 0.0254 + 0.019 * math.sin(2 * math.pi * t)          # 1 Hz, 3.8 cm peak-to-peak
        v_d = 0.019 * 2 * math.pi * math.cos(2 * math.pi * t)
        a_d = -0.019 * (2 * math.pi) ** 2 * math.sin(2 * math.pi * t)
        u1, u2 = ctrl.step(t, x[RigState.X], x[RigState.P1], x[RigState.P2], x_d, v_d, a_d)   # sensors → valves
        rig.step(x, rig.inputs(u1, u2), t)                                # the "hardware"
        if t >= 1.0:
            errors.append(x[RigState.X] - x_d)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    d_n, d_p, b0 = ctrl.deadband(1)
    print(f"RMS position error over the last {duration - 1:.0f} s: {rms * 1e3:.3f} mm")
    print(f"valve 1 deadband: d_n = {d_n:.3f} V, d_p = {d_p:.3f} V, b0 = {b0:+.3f} V; Θ = {np.round(ctrl.theta, 3)}")
    print(f"faults: {ctrl.diagnostics['fault_count']}, saturated samples valve 1: {ctrl.diagnostics['saturation_count1']}")
    return rms


if __name__ == "__main__":
    main()
