"""``sim``: pneuservo's own rig in the loop's process, with the sensor chain of ``sim/closed_loop.py``.

Free-running (``[io.sim] realtime = false``, the default): each write advances the plant by
exactly one period, so a run equals the simulated run of the same plan
(:func:`pneuservo.runs.run`) bit for bit. Paced (``realtime = true``): the loop waits for real deadlines, and a
deadline the loop missed is a period the plant still lives through, with the command held
(the plant catches up to the deadline index at the next read), as a real rig would.
"""

from __future__ import annotations

from typing import Any

from ...constants import SAFE_COMMAND
from ...layouts import Meas
from ..io import BackendError, Capabilities, IOBackend, RunContext, Sample, StatusFlag
from ..simplant import PlantDiverged, SimPlant

__all__ = ["SimBackend"]


class SimBackend(IOBackend):
    """The simulated rig of the run's :class:`~pneuservo.rt.io.RunContext` (see the module docstring)."""

    name = "sim"
    caps = Capabilities(paces=False, hw_watchdog=False, truth=True, simulated=True)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        if context is None:
            raise ValueError("the sim backend needs the run's RunContext (the plant it simulates)")
        self.plant = SimPlant(context.setup)
        self.paced = bool(config.sim.realtime)
        self.sample = Sample(with_truth=True)
        self._held = (SAFE_COMMAND, SAFE_COMMAND)
        self._open = False
        self.catch_up_periods = 0

    def open(self) -> None:
        self._open = True
        self._held = (SAFE_COMMAND, SAFE_COMMAND)

    def start(self, period: float) -> None:
        if abs(period - self.plant.period) > 1e-12:
            raise BackendError(f"sim backend: the loop's period {period} s differs from the rig's control_period "
                               f"{self.plant.period} s")
        self.period = period

    def read(self, k: int) -> Sample:
        plant = self.plant
        try:
            while self.paced and plant.k < k:  # deadlines the loop missed: the plant lived through them
                plant.sample()
                plant.apply(*self._held)
                self.catch_up_periods += 1
        except PlantDiverged as exc:
            raise BackendError(str(exc)) from None
        meas = plant.sample()
        s = self.sample
        s.index = plant.k
        s.t = meas[Meas.T]
        s.x = meas[Meas.X]
        s.p1 = meas[Meas.P1]
        s.p2 = meas[Meas.P2]
        s.status = StatusFlag.PLANT_END if plant.past_end else 0
        s.truth[:] = plant.truth
        return s

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        self._held = (u1, u2)
        try:
            applied = self.plant.apply(u1, u2)
        except PlantDiverged as exc:
            raise BackendError(str(exc)) from None
        tr = self.sample.truth
        tr[6], tr[7] = self.plant.truth[6], self.plant.truth[7]
        return applied

    def safe(self) -> None:
        # the plant takes the held command for any period it still lives through
        self._held = (SAFE_COMMAND, SAFE_COMMAND)

    def close(self) -> None:
        self.safe()
        self._open = False

    def stats(self) -> dict[str, Any]:
        return {"plant_samples": self.plant.k, "catch_up_periods": self.catch_up_periods}

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "paced": self.paced, "plant": "pneuservo simulated rig (in process)"}
