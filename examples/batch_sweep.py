"""A design study in one batch: how does position tracking depend on valve leakage?

Sweeps the leakage of both valves (1–4 % of full conductance) with two noise seeds
each. Every rig first learns its own deadband (calibrate, then freeze, as the paper
does): ``pneuservo.run`` of a list of learning plans runs them in vectorised blocks and
gives what each ended with (``.finals``). Then the paper's controller and a PID track the
1 Hz sine: ``pneuservo.run`` of the 16 plans runs them in blocks on every CPU and returns
one row of metrics per plan (its ``description`` first).
Run: ``python examples/batch_sweep.py``.
"""

import dataclasses

import pneuservo
from pneuservo.plant import default_rig
from pneuservo.sim.scenario import Calibration, ControllerKind, builtin_scenario

LEAKAGE = (0.01, 0.02, 0.03, 0.04)  # fraction of the full conductance, each path
SEEDS = (0, 1)


def leaky_rig(fraction: float):
    rig = default_rig()
    return dataclasses.replace(
        rig,
        valve_base=dataclasses.replace(rig.valve_base, leakage_fraction=fraction),
        valve_rod=dataclasses.replace(rig.valve_rod, leakage_fraction=fraction),
    )


def main(duration: float = 3.0, workers: int | None = None) -> list[dict]:
    rigs = [leaky_rig(f) for f in LEAKAGE]
    learned = pneuservo.run([pneuservo.prepare_learning(rig) for rig in rigs], workers=workers)
    calibrations = [final.calibration for final in learned.finals]
    base = builtin_scenario("position_adaptive").replace(calibration=Calibration.NONE, duration=duration,
                                                         metrics_start=duration - 1.0)
    plans = []
    for fraction, rig, cal in zip(LEAKAGE, rigs, calibrations):
        for seed in SEEDS:
            for kind in (ControllerKind.APC, ControllerKind.PID):
                # the scenario as written, on this rig (rig_defaults=False: not moved, no rig starting gains)
                plans.append(pneuservo.prepare(base.replace(seed=seed, controller=kind), rig=rig, rig_defaults=False,
                                               calibration=cal if kind is ControllerKind.APC else None,
                                               description={"leakage": fraction, "seed": seed,
                                                            "controller": kind.value}))
    batch = pneuservo.run(plans, workers=workers)
    print(f"{len(plans)} runs, {batch.simulated_time:.0f} simulated s in {batch.wall_time:.1f} s "
          f"({batch.throughput:.0f} per wall s, learning runs not counted)")
    print("leakage  controller  RMS error over the last second (mm, mean of the seeds)")
    for fraction in LEAKAGE:
        for kind in ("apc", "pid"):
            errors = [r["rms_error"] for r in batch.rows if r["leakage"] == fraction and r["controller"] == kind]
            print(f"{fraction:7.0%}  {kind:10s}  {1e3 * sum(errors) / len(errors):.3f}")
    return batch.rows


if __name__ == "__main__":
    main()
