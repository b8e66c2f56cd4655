"""HIL at real 1 kHz over loopback: a calibration then the 1 Hz position run track like the same pair in process.

The plant server runs free on its own 1 kHz clock in another process and paces the loop; a
command that arrives late is applied a period late, a pause of the machine is a missed period.
This is a shared VM, so the safety rules here tolerate a few misses (50 in a row, 20 % of a
second) and the server's watchdog 50 silent periods: the test is about tracking, and the
timing figures are the benchmark's (``pneuservo.rt.bench``), never asserted. An attempt whose
loop tripped on, or was dominated by, missed periods is tried again (the machine's timing,
not HIL's tracking); the test skips, naming the misses, if every attempt was.
"""

from __future__ import annotations

import pytest

from pneuservo.rt.bench import hil_tracking, short_learning
from pneuservo.rt.safety import TripReason
from pneuservo.sim.scenario import Calibration, builtin_scenario

#: a run whose loop missed more than this fraction of its periods, or tripped on missed
#: periods, says how this shared VM kept time, not how HIL tracks: it is tried again
MAX_MISSED_FRACTION = 0.05
ATTEMPTS = 4
_MISS_TRIPS = (TripReason.CONSECUTIVE_MISSES, TripReason.MISS_RATE)


def _spoiled_by_the_machine(report) -> bool:
    """True if ``report`` (a runtime report) ended on, or was dominated by, missed periods."""
    outcome = report.outcome
    tripped = outcome.trip is not None and outcome.trip.reason in _MISS_TRIPS
    return tripped or outcome.misses > MAX_MISSED_FRACTION * max(outcome.periods, 1)


@pytest.mark.slow
def test_calibration_and_1hz_run_at_1khz_track_within_10_percent_of_in_process():
    learn = short_learning(4.0, (2.0,))  # 2 s of the paper's deadband learning (one 2 Hz segment)
    position = builtin_scenario("position_adaptive").replace(duration=3.0, metrics_start=1.0,
                                                             calibration=Calibration.NONE)
    spoiled = []
    for _ in range(ATTEMPTS):
        r = hil_tracking(learn, position)
        learning, run = r["learning"], r["run"]
        if _spoiled_by_the_machine(learning) or (run is not None and _spoiled_by_the_machine(run)):
            spoiled.append((learning.outcome.misses, None if run is None else run.outcome.misses))
            continue
        break
    else:
        pytest.skip(f"this machine missed too many 1 kHz periods in all {ATTEMPTS} attempts (misses of the "
                    f"calibration, run: {spoiled}); the timing figures are pneuservo bench's")
    assert learning.exit_code == 0, learning.message
    assert run is not None and run.exit_code == 0, run.message if run else "no run"
    assert run.outcome.completed and run.summary["strategy"] == "device"
    assert 0.9 <= r["ratio"] <= 1.1, r
    # the HIL calibration learned on the same plant: close to the in-process one (not equal: real timing)
    assert abs(learning.calibration.valve1.d_p - r["calibration_in_process"].valve1.d_p) < 0.1
