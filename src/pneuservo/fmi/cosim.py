"""A small co-simulation master: a controller FMU and a plant FMU in one closed loop, through fmpy.

At each communication point ``t_k = k·T`` (Gauss-Seidel, the order of ``sim/closed_loop.py``):
read the plant's sensors ``x``, ``p1``, ``p2``; set them as the controller's inputs; read its
``u1``, ``u2`` (computed from those inputs, direct feedthrough); set them as the plant's inputs;
``doStep`` both over ``T``. With pneuservo's two FMUs of the same scenario this is the
simulator's loop, so the result equals ``pneuservo simulate`` of that scenario (tests/fmi).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

__all__ = ["cosimulate", "COSIM_SIGNALS"]

#: the signals :func:`cosimulate` records, with their units
COSIM_SIGNALS = {"t": "s", "x_meas": "m", "p1_meas": "Pa", "p2_meas": "Pa", "u1_cmd": "V", "u2_cmd": "V"}


def _step_size(md: Any) -> float | None:
    ex = md.defaultExperiment
    return None if ex is None or ex.stepSize is None else float(ex.stepSize)


def cosimulate(controller: str | os.PathLike, plant: str | os.PathLike, duration: float,
               period: float | None = None, plant_outputs: tuple[str, ...] = (),
               controller_outputs: tuple[str, ...] = (), order: str = "gauss-seidel") -> dict[str, np.ndarray]:
    """Close the loop between the ``controller`` FMU and the ``plant`` FMU for ``duration`` s.

    Parameters
    ----------
    controller, plant : path
        FMI 2.0 co-simulation FMUs; the controller with inputs ``x``, ``p1``, ``p2`` and outputs
        ``u1``, ``u2`` (pneuservo's), the plant with inputs ``u1``, ``u2`` and outputs ``x``,
        ``p1``, ``p2`` (SI units).
    duration : float
        Simulated time, s (a whole number of periods is run: ``round(duration / period)``).
    period : float, optional
        The communication step, s; default the controller's default-experiment step.
    plant_outputs : tuple of str
        More plant outputs to record (``true.x``, ``valve.u1``, …), under their own names.
    controller_outputs : tuple of str
        More controller outputs to record (``valve1.d_n``, ``theta.m``, …), under their own names.
    order : str
        ``"gauss-seidel"`` (the module docstring: the simulator's loop) or ``"jacobi"``: at each point
        read both FMUs' outputs first, then set both's inputs, then step (each command one period late:
        the simulator's ``computation_delay = true``).

    Returns
    -------
    dict of ndarray
        :data:`COSIM_SIGNALS`, ``plant_outputs`` and ``controller_outputs``, one row per period (the values at ``t_k``;
        the commands those computed from them).
    """
    from ..params import ParameterError
    from ..rt.backends.fmu import FmuSlave, check_fmu

    if order not in ("gauss-seidel", "jacobi"):
        raise ParameterError(f"order = {order!r}: allowed values are 'gauss-seidel', 'jacobi'")
    jacobi = order == "jacobi"
    md_c = check_fmu(controller, "controller FMU")
    md_p = check_fmu(plant, "plant FMU")
    T = float(period if period is not None else (_step_size(md_c) or _step_size(md_p)))
    n = int(round(duration / T))
    c = FmuSlave(controller, ["x", "p1", "p2"], ["u1", "u2", *controller_outputs], md_c)
    p = FmuSlave(plant, ["u1", "u2"], ["x", "p1", "p2", *plant_outputs], md_p)
    n_p = len(plant_outputs)
    rec = np.empty((n, 6 + n_p + len(controller_outputs)))
    try:
        c.start(0.0, n * T)
        p.start(0.0, n * T)
        ci, pi = c.inputs, p.inputs
        for k in range(n):
            m = p.get_outputs()
            if jacobi:
                u = c.get_outputs()
            ci[0], ci[1], ci[2] = m[0], m[1], m[2]
            c.set_inputs()
            if not jacobi:
                u = c.get_outputs()
            pi[0], pi[1] = u[0], u[1]
            p.set_inputs()
            t = k * T
            row = rec[k]
            row[0], row[1], row[2], row[3], row[4], row[5] = t, m[0], m[1], m[2], u[0], u[1]
            for j in range(n_p):
                row[6 + j] = m[3 + j]
            for j in range(len(controller_outputs)):
                row[6 + n_p + j] = u[2 + j]
            c.do_step(t, T)
            p.do_step(t, T)
    finally:
        c.close()
        p.close()
    names = [*COSIM_SIGNALS, *plant_outputs, *controller_outputs]
    return {name: rec[:, j].copy() for j, name in enumerate(names)}
