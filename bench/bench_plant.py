"""Benchmark: one compiled RK4 substep of the rig (target ≤ 250 ns on the reference machine).

Run with ``python bench/bench_plant.py``. All loops are compiled (no Python overhead);
best of several repeats, in ns per RK4 substep:

1. ``rig_step(..., n_sub=10, ...)`` once per 1 ms control sample (the contract's use;
   this is the figure compared with the 250 ns target);
2. ``rig_advance_sample``: 10 substeps plus the anti-alias filters after each;
3. ``rig_step(..., n_sub=1, ...)`` per call: adds the cost of one compiled call
   (argument passing and reference counting of four arrays).
"""

from __future__ import annotations

import time

import numba
import numpy as np

from pneuservo.plant import Rig, S, default_rig, rig_advance_sample, rig_step, sensors_init
from pneuservo.plant.sensors import N_SENSOR_STATE

TARGET_NS = 250.0


@numba.njit  # no cache: a cached caller would not see kernel edits
def _many_substeps(x, inp, p, h, n, work):
    # one substep per call, inside a compiled loop
    for k in range(n):
        rig_step(k * h, x, inp, p, h, 1, work)


@numba.njit  # no cache: a cached caller would not see kernel edits
def _many_periods(x, inp, p, h, n_sub, n, work):
    # one call per control sample, n_sub substeps each
    for k in range(n):
        rig_step(k * h * n_sub, x, inp, p, h, n_sub, work)


@numba.njit  # no cache: a cached caller would not see kernel edits
def _many_samples(x, inp, p, sp, h, n_sub, n, work, sstate):
    for k in range(n):
        rig_advance_sample(k * h * n_sub, x, inp, p, sp, h, n_sub, work, sstate)


def _best_of(fn, repeats=7):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    rig = Rig(default_rig())
    inp = rig.inputs(6.2, 3.9)  # both valves open: every flow branch is exercised
    x0 = rig.initial_state(p1=300e3, p2=250e3)
    x0[S.Z1], x0[S.Z2] = 1.2, -1.1
    n = 200_000
    x = x0.copy()
    _many_substeps(x, inp, rig.p, rig.h, 10, rig.work)  # compile / load cache

    def run_substeps():
        x[:] = x0
        _many_substeps(x, inp, rig.p, rig.h, n, rig.work)

    ns_sub_call = _best_of(run_substeps) / n * 1e9
    _many_periods(x, inp, rig.p, rig.h, rig.n_sub, 2, rig.work)

    def run_periods():
        x[:] = x0
        _many_periods(x, inp, rig.p, rig.h, rig.n_sub, n // rig.n_sub, rig.work)

    ns_sub = _best_of(run_periods) / n * 1e9
    sstate = np.zeros(N_SENSOR_STATE)
    sensors_init(x0, rig.sp, 0.0, sstate)
    _many_samples(x, inp, rig.p, rig.sp, rig.h, rig.n_sub, 2, rig.work, sstate)
    m = n // rig.n_sub

    def run_samples():
        x[:] = x0
        _many_samples(x, inp, rig.p, rig.sp, rig.h, rig.n_sub, m, rig.work, sstate)

    ns_sample = _best_of(run_samples) / m * 1e9
    print(f"RK4 substep, rig_step(n_sub=10) per sample:  {ns_sub:7.1f} ns  (target <= {TARGET_NS:.0f} ns)")
    print(f"RK4 substep + filters, rig_advance_sample:   {ns_sample / rig.n_sub:7.1f} ns  "
          f"({ns_sample / 1e3:.2f} us per 1 ms control sample)")
    print(f"RK4 substep, rig_step(n_sub=1) per call:     {ns_sub_call:7.1f} ns  (includes one compiled call)")
    print("PASS" if ns_sub <= TARGET_NS else "ABOVE TARGET")


if __name__ == "__main__":
    main()
