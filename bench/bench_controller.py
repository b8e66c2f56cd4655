"""Benchmark of the adaptive controller step.

Run: ``/tmp/venv/bin/python bench/bench_controller.py``

* µs per ``AdaptiveController.step()`` call from Python (target ≤ 5 µs): what a hand-written
  1 kHz loop pays per sample;
* ns per :func:`apc_step` call inside a compiled loop (what the closed-loop kernel pays).
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from pneuservo.control import AdaptiveController, apc_step
from pneuservo.signals import N_REF, R


@numba.njit(cache=True)
def _compiled_loop(state, params, n, stroke):
    meas = np.zeros(4)
    ref = np.zeros(N_REF)
    out = np.zeros(2)
    acc = 0.0
    for k in range(n):
        t = k * 1e-3
        meas[0] = t
        meas[1] = 0.5 * stroke + 0.01 * math.sin(6.283 * t)
        meas[2] = 3.0e5 + 2.0e4 * math.sin(12.0 * t)
        meas[3] = 2.8e5
        ref[R.X_D] = 0.5 * stroke
        apc_step(state, params, meas, ref, out)
        acc += out[0]
    return acc


def main(n_python: int = 200_000, n_compiled: int = 2_000_000) -> dict:
    ctrl = AdaptiveController()
    L = ctrl.cylinder.stroke
    xs = [0.5 * L + 0.01 * math.sin(6.283 * k * 1e-3) for k in range(1000)]
    step = ctrl.step
    for k in range(1000):  # warm-up
        step(k * 1e-3, xs[k], 3e5, 2.8e5, 0.5 * L)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for k in range(n_python // 5):
            step(k * 1e-3, xs[k % 1000], 3e5, 2.8e5, 0.5 * L)
        best = min(best, (time.perf_counter() - t0) / (n_python // 5))
    us_python = best * 1e6

    ctrl.reset()
    _compiled_loop(ctrl.state, ctrl.params, 10, L)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        _compiled_loop(ctrl.state, ctrl.params, n_compiled, L)
        best = min(best, (time.perf_counter() - t0) / n_compiled)
    ns_kernel = best * 1e9
    print(f"AdaptiveController.step() from Python: {us_python:.2f} µs/call (target ≤ 5 µs)")
    print(f"apc_step inside a compiled loop:      {ns_kernel:.0f} ns/call")
    return {"python_us_per_step": us_python, "kernel_ns_per_step": ns_kernel}


if __name__ == "__main__":
    main()
