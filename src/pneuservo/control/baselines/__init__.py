"""Baseline position controllers that engineers use instead of the paper's controller.

All share the controller kernel contract of docs/architecture.md::

    step(state, params, meas, ref, out) -> None

and drive the two valves **antisymmetrically** from one signed command ``u`` (V):
valve 1 (base chamber) gets ``5 V + u``, valve 2 (rod chamber) ``5 V − u``, so ``u > 0``
fills chamber 1 and exhausts chamber 2 (extends the rod). Each valve's command is
saturated to [0, 10] V. The velocity estimate is the paper's (§3): backward difference
of the measured position through a 2nd-order Butterworth (100 Hz by default), the
controllers' shared :func:`~pneuservo.control.controller._velocity_estimate`. A non-finite measurement or
reference gives the safe command (5 V on both valves: spools centred, the overlap holds
the air), counts a fault and restarts the filters on the next valid sample; integrators
are left as they were.

1. **PID** (:func:`~pneuservo.control.baselines.pid.pid_step`, :class:`PIDGains`): ``u = Kp e + I − Kd v̂`` with
   ``e = x_d − x`` — derivative on the measurement (no derivative kick from the
   reference), no feed-forward, no deadband compensation. Anti-windup by
   **back-calculation** (Åström & Hägglund, *Advanced PID Control*, 2006, §3.5):
   ``İ = Ki e + (u_sat − u_cmd)/T_t``, forward Euler at the control period, where
   ``u_sat − u_cmd`` is the part of the command the valves could not take. Under a
   sustained saturation the integrator settles at a bounded value instead of growing.
2. **PID + fixed deadband inverse** (same kernel, :class:`PIDDeadbandGains`): the usual
   industrial fix. Each valve's command relative to centre ``w`` (``+u`` for valve 1,
   ``−u`` for valve 2) gets a fixed jump of the *nominal* overlap in its direction —
   ``+d_p`` for ``w ≥ ε``, ``−d_n`` for ``w ≤ −ε`` — and in the small band ``|w| < ε``
   the jump is faded in linearly (``w + d·w/ε``) so that sensor noise around zero does
   not chatter the spool between the two overlaps. The nominal 0.38 V each side is a
   datasheet-style value, one number for both valves and sides (the default rig's mean
   overlap), deliberately *not* each edge's true overlap (0.295–0.452 V).
3. **Sliding mode** (:func:`~pneuservo.control.baselines.smc.smc_step`, :class:`SMCGains`), in the style of the
   model-based pneumatic SMCs the literature compares against (Bone & Ning 2007,
   IEEE/ASME T-Mech 12(5); Smaoui, Brun & Thomasset 2005): the valve voltage sets the
   rate of the net force, so the surface is third order in the position error,
   ``s = ë + 3λė + 3λ²e + λ³∫e`` (``(d/dt + λ)³ ∫e``; without integral action
   ``s = ë + 2λė + λ²e``), with ``e = x − x_d`` and the acceleration estimated from
   the measured pressures through the nominal force balance
   ``â = (p1 a1 − p2 a2 − p_atm(a1 − a2) − c v̂ − F_c tanh(v̂/v_c))/m``. With the
   chamber model of Eq. 2 (adiabatic) and a nominal linear valve flow gain ``K_q``
   (kg/s per V beyond the overlap, ``ṁ1 = K_q u = −ṁ2``):
   ``m x''' = b u − k_p ẋ − c ẍ``, ``b = γRT K_q (a1/V1 + a2/V2)``,
   ``k_p = γ(p1 a1²/V1 + p2 a2²/V2)``; the control is
   ``u = u_eq − K sat(s/φ)``, ``u_eq = [m(x_d''' − k2 ë − k1 ė − k0 e) + k_p v̂ + c â]/b``
   (``x_d'''`` by a backward difference of ``a_d``), followed by the same fixed nominal
   deadband inverse as (2) (set the overlaps to 0 to remove it). Inside the boundary
   layer ``|s| < φ`` the law is linear and continuous; the ideal closed loop has
   poles at ``−λ`` (triple) and ``−β = −bK/(mφ)``. The integral is clamped to
   ``±integral_limit`` and frozen while a valve saturates.

The paper's controller without model adaptation (the fourth baseline) is
:class:`pneuservo.control.apc.AdaptiveController` with ``adapt_theta`` off.

Gains
-----
The shipped defaults are the result of the equal-budget closed-loop tuning in
:mod:`pneuservo.tuning.procedure` (:func:`~pneuservo.tuning.procedure.baseline_stage`: PID
``Kp, Ki, Kd``; SMC ``λ, K, φ``; same cost and scenarios as the paper's controller's position
stage). The values, the procedure and the measured table are in docs/tuning.md. The start
points of that search (``BASELINE_PARAMS`` in ``tuning/procedure.py``) came from a linearisation of the
default rig at mid-stroke (``x/u ≈ K_v/(s(s²/ω_n² + 2ζs/ω_n + 1))``, ``K_v ≈ 1.4 m/s per V``,
``ω_n ≈ 417 rad/s``, ``ζ ≈ 0.12``): PID ``Kp = 40 V/m``, ``Ki = 400 V/(m·s)``,
``Kd = 0.01 V·s/m``; SMC ``λ = 130 rad/s``, ``K = 3 V``, ``φ = 800 m/s²``. ``K_q = 3.2e-3
kg/(s·V)`` is the SMC's nominal flow estimate.
"""

from __future__ import annotations

from typing import Any

from ...params import ParameterError, from_dict
from .common import BaselineController, deadband_inverse
from .pid import (
    N_PID_PARAM,
    N_PID_STATE,
    PID_SIGNALS,
    PIDController,
    PIDDeadbandGains,
    PIDGains,
    PidParam,
    PidState,
    pack_pid,
    pid_step,
)
from .smc import N_SMC_PARAM, N_SMC_STATE, SMC_SIGNALS, SMCController, SMCGains, SmcParam, SmcState, pack_smc, smc_step

__all__ = [
    "PidParam", "PidState", "SmcParam", "SmcState", "N_PID_PARAM", "N_PID_STATE", "N_SMC_PARAM", "N_SMC_STATE",
    "PID_SIGNALS", "SMC_SIGNALS", "PIDGains", "PIDDeadbandGains", "SMCGains", "pack_pid", "pack_smc",
    "deadband_inverse", "pid_step", "smc_step", "BaselineController", "PIDController", "SMCController",
    "BASELINE_GAINS", "build_baseline",
]

#: Gains class of each baseline, by the scenario's controller name.
BASELINE_GAINS: dict[str, type] = {"pid": PIDGains, "pid_deadband": PIDDeadbandGains, "smc": SMCGains}


def build_baseline(kind: str, rig: Any, overrides: dict[str, Any]) -> PIDController | SMCController:
    """A baseline controller for ``rig`` from a scenario's ``baseline`` table.

    Parameters
    ----------
    kind : str
        ``"pid"``, ``"pid_deadband"`` or ``"smc"``.
    rig : RigParams
        Only what a controller may know is used: cylinder geometry, control period and
        atmospheric pressure (never the true valve overlaps).
    overrides : dict
        Gains to change from the defaults (keys of the gains class); unknown keys are
        errors naming the key.
    """
    if kind not in BASELINE_GAINS:
        raise ParameterError(f"baseline kind = {kind!r}: allowed values are {', '.join(map(repr, BASELINE_GAINS))}")
    gains = from_dict(BASELINE_GAINS[kind], dict(overrides), path="baseline")
    if kind == "smc":
        return SMCController(rig.cylinder, gains, rig.control_period, rig.supply.atmospheric_pressure)
    return PIDController(gains, rig.control_period)
