"""A plant written in Python behind pneuservo's runtime: the ``plant`` backend (docs/realtime.md).

``examples/io_plant.toml`` names ``user_plant.py:make_plant``; with it every runtime
command runs against this model instead of a rig:

    pneuservo calibrate --io examples/io_plant.toml --out out/plant/deadband.toml
    pneuservo run position_adaptive --io examples/io_plant.toml --calibration out/plant/deadband.toml --out out/plant
    pneuservo tune --io examples/io_plant.toml --calibration out/plant/deadband.toml --trials 5

The model is deliberately simple and is not pneuservo's (``pneuservo.plant``): a
double-acting cylinder with isothermal chambers, two proportional valves whose flow grows
linearly with the spool opening beyond an overlap (supply side: with the pressure
difference to the supply; exhaust side: with that to atmosphere), viscous and Coulomb
friction and hard end stops, integrated with 5 explicit Euler steps per 1 ms control
period. Replace it with your own model (a LabVIEW or Simulink gateway, a Python model of
your rig): only ``reset``, ``read`` and ``write`` are needed (``pneuservo.rt.UserPlant``).

Run ``python examples/user_plant.py`` for a 3 s run through the runtime.
"""

import math

R_AIR_T = 287.0 * 293.15  # J/kg: gas constant of air times the temperature, isothermal chambers
P_ATM = 101325.0          # Pa


class CylinderPlant:
    """A pneumatic cylinder with two 0-10 V proportional valves (SI units; 5 V closes both valves).

    Parameters
    ----------
    bore, rod, stroke : float
        Piston and rod diameters and the stroke, m.
    mass : float
        Moving mass, kg.
    supply : float
        Supply pressure, Pa absolute.
    flow : float
        Valve mass flow per volt of opening beyond the overlap at the full pressure difference, kg/(s·V).
    overlap : float
        Spool overlap, V either side of 5 V (the deadband the calibration learns).
    period : float
        Control period, s (one ``write`` advances the plant this long).
    """

    def __init__(self, bore=0.027, rod=0.0079, stroke=0.0508, mass=0.1, supply=620e3, flow=0.002, overlap=0.45,
                 period=0.001, substeps=5):
        self.a1 = math.pi * bore ** 2 / 4
        self.a2 = self.a1 - math.pi * rod ** 2 / 4
        self.stroke, self.mass, self.supply = stroke, mass, supply
        self.flow, self.overlap = flow, overlap
        self.dead = 3e-6  # m³ of each chamber at its end of the stroke
        self.period = period
        self.h = period / substeps
        self.substeps = substeps
        self.reset(False)

    def reset(self, clamped):
        """At rest at mid-stroke, the base chamber at 300 kPa, the rod chamber balancing it; ``clamped``: the rod
        held there."""
        self.clamped = clamped
        self.x, self.v = self.stroke / 2, 0.0
        self.p1 = 300e3
        self.p2 = (self.p1 * self.a1 - P_ATM * (self.a1 - self.a2)) / self.a2

    def read(self):
        return self.x, self.p1, self.p2

    def _mass_flow(self, u, p):
        """Mass flow into a chamber at pressure p (Pa) from a valve at u (V), kg/s."""
        opening = u - 5.0
        if abs(opening) <= self.overlap:
            return 0.0
        if opening > 0:  # to the supply
            return self.flow * (opening - self.overlap) * (self.supply - p) / (self.supply - P_ATM)
        return self.flow * (opening + self.overlap) * (p - P_ATM) / (self.supply - P_ATM)

    def write(self, u1, u2):
        h = self.h
        for _ in range(self.substeps):
            v1 = self.dead + self.a1 * self.x
            v2 = self.dead + self.a2 * (self.stroke - self.x)
            dp1 = (R_AIR_T * self._mass_flow(u1, self.p1) - self.p1 * self.a1 * self.v) / v1
            dp2 = (R_AIR_T * self._mass_flow(u2, self.p2) + self.p2 * self.a2 * self.v) / v2
            self.p1 = min(max(self.p1 + h * dp1, P_ATM), self.supply)
            self.p2 = min(max(self.p2 + h * dp2, P_ATM), self.supply)
            if self.clamped:
                continue
            force = self.p1 * self.a1 - self.p2 * self.a2 - P_ATM * (self.a1 - self.a2) - 10.0 * self.v
            force -= 1.0 * math.tanh(self.v / 1e-3)  # Coulomb friction, 1 N
            self.v += h * force / self.mass
            self.x += h * self.v
            if self.x < 0.0 or self.x > self.stroke:  # end stops
                self.x = min(max(self.x, 0.0), self.stroke)
                self.v = 0.0


def make_plant(**options):
    """The callable ``[io.plant] target`` names; ``[io.plant] options`` are its keyword arguments."""
    return CylinderPlant(**options)


def main(duration: float = 3.0) -> float:
    from pathlib import Path

    from pneuservo import prepare, run
    from pneuservo.rt import RunOutput, load_io_config
    from pneuservo.sim.scenario import Calibration, builtin_scenario

    io = load_io_config(Path(__file__).with_name("io_plant.toml"))
    sc = builtin_scenario("position_adaptive").replace(duration=duration, metrics_start=duration / 2,
                                                       calibration=Calibration.NONE)
    report = run(prepare(sc, io=io), out=RunOutput(install_signals=False))  # the [io] table names no rig file
    rms = report.summary["metrics"]["rms_error"]
    print(f"{sc.name} for {duration:g} s on the plant of examples/user_plant.py: {report.outcome.samples} samples, "
          f"{report.message}, RMS error {rms * 1e3:.3f} mm (the controller's initial deadband, no calibration)")
    return rms


if __name__ == "__main__":
    main()
