"""HIL tracking: a calibration then the 1 Hz position run through the plant server, against the same pair in process.

* **lockstep** (the assertion): the server advances one period per command, so the HIL pair
  must equal the in-process pair exactly: the same learned deadband, the same RMS error.
* **real time** (a report): the server runs free on its own 1 kHz clock in another process and
  paces the loop; a command that arrives late is applied a period late, a pause of the machine
  is a missed period. On this shared VM the safety rules tolerate a few misses (50 in a row,
  20 % of a second). A pair that completes must track within 10 % of in process; a pair that
  ended on missed periods says how the machine kept time, not how HIL tracks: it is reported
  (a warning naming the misses), and it fails when ``PNEUSERVO_REQUIRE_RT=1`` is set (a machine
  that is expected to keep 1 kHz). Any other ending fails. The timing figures themselves are
  the benchmark's (``pneuservo.bench.realtime``), never asserted.
"""

from __future__ import annotations

import os
import warnings

import pytest

from pneuservo.bench.realtime import hil_tracking
from pneuservo.rt.safety import TripReason
from pneuservo.rt.session import RunOutput, learning_first, play, with_calibration
from pneuservo.runs import run
from pneuservo.sim.plan import prepare, prepare_learning
from pneuservo.sim.scenario import Calibration, builtin_scenario

from .helpers import short_learning, start_server, stop_server, udp_io

#: a run whose loop missed more than this fraction of its periods, or tripped on missed periods, is the machine's
MAX_MISSED_FRACTION = 0.05
_MISS_TRIPS = (TripReason.CONSECUTIVE_MISSES, TripReason.MISS_RATE)
REQUIRE_RT = os.environ.get("PNEUSERVO_REQUIRE_RT", "") == "1"


def _position(duration: float):
    return builtin_scenario("position_adaptive").replace(duration=duration, metrics_start=duration / 3,
                                                         calibration=Calibration.NONE)


def _spoiled_by_the_machine(report) -> bool:
    """True if ``report`` (a runtime report) ended on, or was dominated by, missed periods."""
    outcome = report.outcome
    tripped = outcome.trip is not None and outcome.trip.reason in _MISS_TRIPS
    return tripped or outcome.misses > MAX_MISSED_FRACTION * max(outcome.periods, 1)


def test_lockstep_calibration_and_run_equal_in_process():
    from pneuservo.sim.metrics import scenario_metrics
    from pneuservo.sim.run import build_rig

    learn, position = short_learning(2.0, (2.0,)), _position(1.5)
    cal_in = run(prepare_learning(build_rig(position), learn)).final.calibration
    rms_in = scenario_metrics(run(prepare(position, calibration=cal_in)), position)["rms_error"]
    proc, port = start_server("--mode", "lockstep", "--no-feed")
    try:
        io = udp_io(port, timeout=0.5)
        plan = prepare(position, io=io)
        learning = play(learning_first(plan, learn), RunOutput(install_signals=False))
        assert learning.exit_code == 0 and learning.calibration is not None, learning.message
        report = play(with_calibration(plan, learning.calibration), RunOutput(install_signals=False))
    finally:
        stop_server(proc)
    assert learning.calibration.valve1 == cal_in.valve1 and learning.calibration.valve2 == cal_in.valve2
    assert report.exit_code == 0 and report.outcome.completed, report.message
    assert report.summary["metrics"]["rms_error"] == rms_in


@pytest.mark.slow
def test_real_time_hil_tracking_is_reported_and_tracks_when_it_completes():
    learn = short_learning(4.0, (2.0,))  # 2 s of the paper's deadband learning (one 2 Hz segment)
    r = hil_tracking(learn, _position(3.0))
    learning, run = r["learning"], r["run"]
    reports = [("calibration", learning)] + ([("run", run)] if run is not None else [])
    spoiled = [name for name, rep in reports if _spoiled_by_the_machine(rep)]
    line = (f"real-time HIL: calibration {learning.message} ({learning.outcome.misses} missed of "
            f"{learning.outcome.periods}); run {run.message if run else 'not run'}"
            f"{f' ({run.outcome.misses} missed of {run.outcome.periods})' if run else ''}; RMS ratio {r['ratio']:.3f}")
    print(line)
    if spoiled:
        if REQUIRE_RT:
            pytest.fail(f"PNEUSERVO_REQUIRE_RT=1 but this machine missed too many 1 kHz periods ({', '.join(spoiled)}): "
                        f"{line}")
        warnings.warn(f"not a tracking result, the machine's timing: {line}", stacklevel=1)
        # missed periods are the only acceptable ending of a run that did not complete
        assert all(rep.exit_code == 0 or rep.outcome.trip.reason in _MISS_TRIPS for _, rep in reports), line
        return
    assert learning.exit_code == 0, learning.message
    assert run is not None and run.exit_code == 0, run.message if run else "no run"
    assert run.outcome.completed and run.summary["strategy"] == "device"
    assert 0.9 <= r["ratio"] <= 1.1, line
    # the HIL calibration learned on the same plant: close to the in-process one (not equal: real timing)
    assert abs(learning.calibration.valve1.d_p - r["calibration_in_process"].valve1.d_p) < 0.1
