"""The paper's controller as one compiled step (paper §2, with the corrections of docs/controller.md).

Kernel contract (docs/architecture.md)::

    apc_step(state, params, meas, ref, out) -> None

``state`` (float64[N_STATE], layout :class:`~pneuservo.control.apc_layout.ApcState`) holds
the adapted estimates (``b0, d_n, d_p`` per valve, ``Θ``), the run-time flags (mode,
adapt_b0, adapt_deadband, adapt_theta), filter memories and diagnostics. ``params``
(layout :class:`~pneuservo.control.apc_layout.ApcParam`) is packed by
:func:`~pneuservo.control.apc_config.pack_params`. ``meas`` uses
:class:`~pneuservo.layouts.Meas`, ``ref`` :class:`~pneuservo.layouts.Ref`; ``out``
receives the two valve voltages (0-10 V, 5 V = centre).

One sample, all signals at ``t_k`` (forward Euler for every adaptation law):

1. validate the measurement (and the reference entries of the active mode); on failure
   write the safe command (both valves 5 V: spool centred, chambers hold their air),
   raise the fault flag, count it, and leave every adapted quantity untouched;
2. velocity: backward difference of ``x`` through a 2nd-order Butterworth (§3);
3. position mode: ``s, w`` (Eq. 3-4), ``F_d = YΘ − K s`` (Eq. 21), ``Ḟ_d`` analytic or by
   a filtered backward difference; force split (docs/controller.md §4) and caps;
4. force loop per chamber (Eq. 24, :mod:`~pneuservo.control.force_loop`), exact deadband
   inverse (Eq. 16), ``u = 5 V + u_model`` saturated to [0, 10] V;
5. adaptation (Eq. 27/29), each paused while its conditions fail (see
   docs/controller.md §6): a valve's ``B`` while that valve saturates; ``Θ`` while either
   valve saturates or a desired chamber force is capped.

Compile options: :mod:`pneuservo._jit` (every kernel ``apc_step`` reaches allocates nothing).
"""

from __future__ import annotations

import math

from .._jit import inline_ir, kernel
from ..constants import P_ATM, SAFE_COMMAND
from ..dsp import biquad_step
from ..layouts import Meas, Ref
from ..plant.cylinder import chamber_volumes_kernel, net_force_kernel
from . import adaptive_model as _am
from . import deadband as _db
from . import force_split as _fs
from .apc_layout import (
    DFD_MODEL,
    FAULT_INTERNAL,
    FAULT_MEAS_NONFINITE,
    FAULT_P_RANGE,
    FAULT_REF_NONFINITE,
    FAULT_X_RANGE,
    LEAK_PRESSURE,
    MODE_CHAMBER_FORCE,
    MODE_NET_FORCE,
    MODE_POSITION,
    REG_AT_FEEDFORWARD,
    THETA_REG_DESIRED,
    ApcParam,
    ApcState,
    LyapunovTruth,
)
from .controller import _safe_command, _velocity_estimate
from .force_loop import _desired_flow, _feedforward_flow

__all__ = ["apc_step", "apc_lyapunov"]


@inline_ir
def _fault(state, out, code):
    """Safe command and fault bookkeeping; adapted estimates are not touched."""
    _safe_command(state, out, ApcState.FAULT, ApcState.FAULT_COUNT, ApcState.INIT)
    state[ApcState.FAULT_CODE] = code
    state[ApcState.SAT1] = 0.0
    state[ApcState.SAT2] = 0.0


@inline_ir
def _check(state, params, meas, ref):
    """Fault code (0 = valid) of this sample's measurement and active reference."""
    t = meas[Meas.T]
    x = meas[Meas.X]
    p1 = meas[Meas.P1]
    p2 = meas[Meas.P2]
    if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)):
        return FAULT_MEAS_NONFINITE
    code = 0
    mg = params[ApcParam.X_MARGIN]
    if x < -mg or x > params[ApcParam.L] + mg:
        code |= FAULT_X_RANGE
    if p1 < params[ApcParam.P_MIN] or p1 > params[ApcParam.P_MAX] or p2 < params[ApcParam.P_MIN] or p2 > params[ApcParam.P_MAX]:
        code |= FAULT_P_RANGE
    mode = int(state[ApcState.MODE])
    if mode == MODE_POSITION:
        ok = math.isfinite(ref[Ref.X_D]) and math.isfinite(ref[Ref.V_D]) and math.isfinite(ref[Ref.A_D])
    elif mode == MODE_NET_FORCE:
        ok = math.isfinite(ref[Ref.FN_D]) and math.isfinite(ref[Ref.DFN_D])
    else:
        ok = (math.isfinite(ref[Ref.F1_D]) and math.isfinite(ref[Ref.F2_D])
              and math.isfinite(ref[Ref.DF1_D]) and math.isfinite(ref[Ref.DF2_D]))
    if not ok:
        code |= FAULT_REF_NONFINITE
    return code


@kernel
def apc_step(state, params, meas, ref, out):
    """One 1 kHz sample of the adaptive pneumatic controller (see module docstring).

    Parameters
    ----------
    state : float64[N_STATE]
        Controller state (indices :class:`~pneuservo.control.apc_layout.ApcState`), updated in place.
    params : float64[N_PARAM]
        Packed parameters (indices :class:`~pneuservo.control.apc_layout.ApcParam`).
    meas : float64[4]
        ``Meas.T`` s, ``Meas.X`` m, ``Meas.P1``, ``Meas.P2`` Pa absolute.
    ref : float64[N_REF]
        Reference (indices :class:`~pneuservo.layouts.Ref`); entries of the active mode are used.
    out : float64[2]
        Receives the valve voltages u1, u2 in [0, 10] V.

    Notes
    -----
    Paper Eq. 1-4, 7, 16, 21, 24, 27, 29 with the corrections of docs/controller.md; forward-Euler
    discretisation of the update laws with every signal taken at this sample.
    """
    state[ApcState.STEPS] += 1.0
    code = _check(state, params, meas, ref)
    if code != 0:
        _fault(state, out, code)
        return
    dt = params[ApcParam.DT]
    x = meas[Meas.X]
    a1 = params[ApcParam.A1]
    a2 = params[ApcParam.A2]
    f1 = meas[Meas.P1] * a1  # absolute chamber forces (docs/controller.md §1)
    f2 = meas[Meas.P2] * a2
    mode = int(state[ApcState.MODE])
    init = state[ApcState.INIT] != 0.0

    # velocity estimate (paper §3): backward difference through the Butterworth biquad
    v, vz1, vz2 = _velocity_estimate(x, state[ApcState.X_PREV], state[ApcState.VF_Z1], state[ApcState.VF_Z2], init, dt,
                                     params[ApcParam.VF_B0], params[ApcParam.VF_B1], params[ApcParam.VF_B2],
                                     params[ApcParam.VF_A1], params[ApcParam.VF_A2])

    # chamber volumes from the measured position (clipped to the stroke), volume rates from v
    L = params[ApcParam.L]
    xc = min(max(x, 0.0), L)
    v1, v2 = chamber_volumes_kernel(xc, a1, a2, L, params[ApcParam.V01], params[ApcParam.V02])

    s = 0.0
    xt = 0.0
    wdot = 0.0
    v_d = 0.0
    y5 = 0.0
    dfz1 = state[ApcState.DF_Z1]
    dfz2 = state[ApcState.DF_Z2]
    if mode == MODE_CHAMBER_FORCE:
        f1d = ref[Ref.F1_D]
        f2d = ref[Ref.F2_D]
        df1d = ref[Ref.DF1_D]
        df2d = ref[Ref.DF2_D]
        fd = net_force_kernel(f1d, f2d, params[ApcParam.F_ATM])  # Eq. 1
        dfd = df1d - df2d
    else:
        if mode == MODE_POSITION:
            v_d = ref[Ref.V_D]
            s, xt, w, wdot = _am._sliding(x, v, ref[Ref.X_D], v_d, ref[Ref.A_D], params[ApcParam.LAM])
            # Coulomb entry Y5 = tanh(v/v_c) of the extended regressor (Eq. 7 + θ5 = F_c): F_c·Y5 is
            # exactly ±0 with the default F_c = 0, so F_d and Ḟ_d keep the paper's bits
            fc_desired = params[ApcParam.FC_REG] == THETA_REG_DESIRED
            y5 = _am._coulomb_regressor(v_d if fc_desired else v, params[ApcParam.FC_VC])
            fc_y5 = state[ApcState.TH_FC] * y5
            fd = _am._desired_force(wdot, v, x, state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K],
                                    state[ApcState.TH_ETA], params[ApcParam.K], s) + fc_y5
            if params[ApcParam.DFD_METHOD] == DFD_MODEL:
                # Ḟ_d = Θ̂·Ẏ − K ṡ with ẍ from the adapted model and the measured net force
                # (no double differentiation of x, no filter lag); Θ̂̇ and the jerk of x_d neglected
                acc = ((net_force_kernel(f1, f2, params[ApcParam.F_ATM]) - state[ApcState.TH_C] * v - state[ApcState.TH_K] * x
                        - state[ApcState.TH_ETA]) - fc_y5) / state[ApcState.TH_M]
                dfd = _am._desired_force_rate(acc, v, ref[Ref.A_D], v_d, state[ApcState.TH_M], state[ApcState.TH_C],
                                              state[ApcState.TH_K], params[ApcParam.K], params[ApcParam.LAM])
                dfd = dfd + state[ApcState.TH_FC] * _am._coulomb_regressor_rate(
                    y5, ref[Ref.A_D] if fc_desired else acc, params[ApcParam.FC_VC])
            else:
                if init:
                    dfz1 = 0.0
                    dfz2 = 0.0
                    raw = 0.0
                else:
                    raw = (fd - state[ApcState.FD_PREV]) / dt
                dfd, dfz1, dfz2 = biquad_step(raw, params[ApcParam.DF_B0], params[ApcParam.DF_B1], params[ApcParam.DF_B2],
                                                   params[ApcParam.DF_A1], params[ApcParam.DF_A2], dfz1, dfz2)
        else:
            fd = ref[Ref.FN_D]
            dfd = ref[Ref.DFN_D]
        f1d, f2d, df1d, df2d = _fs._split(fd, dfd, params[ApcParam.F_ATM], params[ApcParam.F0], params[ApcParam.EPS])
    f1d, df1d, cap1 = _fs._cap(f1d, df1d, params[ApcParam.F1_MAX])
    f2d, df2d, cap2 = _fs._cap(f2d, df2d, params[ApcParam.F2_MAX])

    # force loop per chamber (Eq. 24): v̇1 = a1·v, v̇2 = −a2·v, the rod side sees −s
    e1 = f1 - f1d
    e2 = f2 - f2d
    gf = params[ApcParam.GF]
    gv = params[ApcParam.GV]
    gfd = params[ApcParam.GFD]
    gs = params[ApcParam.GS]
    md1 = _desired_flow(v1, a1, a1 * v, f1, e1, df1d, s, gf, gv, gfd, gs)
    md2 = _desired_flow(v2, a2, -a2 * v, f2, e2, df2d, -s, gf, gv, gfd, gs)

    n = int(params[ApcParam.POWER])
    # leakage term: b0 (Eq. 9) or b0·ℓ(p) with the pressure shape of a centre leak (§2.5)
    l1 = 1.0
    l2 = 1.0
    if params[ApcParam.LEAK_MODEL] == LEAK_PRESSURE:
        l1 = _db._leak_shape(meas[Meas.P1], params[ApcParam.P_SUPPLY], P_ATM, params[ApcParam.LEAK_B],
                             params[ApcParam.LEAK_INV_1MB], params[ApcParam.LEAK_PR_LAM], params[ApcParam.LEAK_LAM_SLOPE])
        l2 = _db._leak_shape(meas[Meas.P2], params[ApcParam.P_SUPPLY], P_ATM, params[ApcParam.LEAK_B],
                             params[ApcParam.LEAK_INV_1MB], params[ApcParam.LEAK_PR_LAM], params[ApcParam.LEAK_LAM_SLOPE])
    b01 = state[ApcState.B0_1] * l1
    b02 = state[ApcState.B0_2] * l2
    u1m, reg1 = _db._inverse(md1, b01, state[ApcState.DN_1], state[ApcState.DP_1], n)
    u2m, reg2 = _db._inverse(md2, b02, state[ApcState.DN_2], state[ApcState.DP_2], n)
    c1 = SAFE_COMMAND + u1m
    c2 = SAFE_COMMAND + u2m
    if not (math.isfinite(c1) and math.isfinite(c2)):
        _fault(state, out, FAULT_INTERNAL)
        return
    umin = params[ApcParam.U_MIN]
    umax = params[ApcParam.U_MAX]
    sat1 = c1 < umin or c1 > umax
    sat2 = c2 < umin or c2 > umax
    out[0] = min(max(c1, umin), umax)
    out[1] = min(max(c2, umin), umax)

    # adaptation (Eq. 27, 29), forward Euler; gains masked by the run-time flags
    mreg = int(params[ApcParam.REGRESSOR])
    fb0 = state[ApcState.ADAPT_B0]
    fdb = state[ApcState.ADAPT_DB]
    if fb0 != 0.0 or fdb != 0.0:
        gb0 = params[ApcParam.GPSI_B0] * fb0
        gdn = params[ApcParam.GPSI_DN] * fdb
        gdp = params[ApcParam.GPSI_DP] * fdb
        # where the regressor is evaluated: at the command (Eq. 29 literally) or at the
        # feed-forward part of the desired flow (no force-error feedback): a regressor that
        # depends on the noisy f̃ through the command correlates with f̃ and makes d drift
        # up in proportion to the variance of f̃ (docs/controller.md §5)
        ua1, ra1, ua2, ra2 = u1m, reg1, u2m, reg2
        if params[ApcParam.DB_REG_AT] == REG_AT_FEEDFORWARD:
            mf1 = _feedforward_flow(v1, a1, a1 * v, f1, df1d, gv, gfd)
            mf2 = _feedforward_flow(v2, a2, -a2 * v, f2, df2d, gv, gfd)
            ua1, ra1 = _db._inverse(mf1, b01, state[ApcState.DN_1], state[ApcState.DP_1], n)
            ua2, ra2 = _db._inverse(mf2, b02, state[ApcState.DN_2], state[ApcState.DP_2], n)
        dz = params[ApcParam.DB_DEADZONE]
        if not sat1:
            g1 = 0.0 if abs(e1) < dz else 1.0
            state[ApcState.B0_1], state[ApcState.DN_1], state[ApcState.DP_1] = _db._update_shaped(
                state[ApcState.B0_1], state[ApcState.DN_1], state[ApcState.DP_1], ua1, ra1, e1, a1 / v1, gb0, gdn * g1, gdp * g1,
                dt, n, mreg, params[ApcParam.B0_MAX], params[ApcParam.D_MIN], params[ApcParam.D_MAX], l1)
        if not sat2:
            g2 = 0.0 if abs(e2) < dz else 1.0
            state[ApcState.B0_2], state[ApcState.DN_2], state[ApcState.DP_2] = _db._update_shaped(
                state[ApcState.B0_2], state[ApcState.DN_2], state[ApcState.DP_2], ua2, ra2, e2, a2 / v2, gb0, gdn * g2, gdp * g2,
                dt, n, mreg, params[ApcParam.B0_MAX], params[ApcParam.D_MIN], params[ApcParam.D_MAX], l2)
    if (mode == MODE_POSITION and state[ApcState.ADAPT_THETA] != 0.0
            and not (sat1 or sat2) and cap1 == 0 and cap2 == 0):
        cmax = params[ApcParam.C_MAX]
        kmax = params[ApcParam.K_MAX]
        # update regressor: Y = [ẇ, ẋ, x] (Eq. 27) or Y_d = [ẍ_d, ẋ_d, x_d] (no −Λ(ẋ − ẋ_d)·s term,
        # whose square drives m̂ up under any velocity error); robust dead zone on s; σ-leakage
        if params[ApcParam.TH_REG] == THETA_REG_DESIRED:
            y1, y2, y3 = ref[Ref.A_D], v_d, ref[Ref.X_D]
        else:
            y1, y2, y3 = wdot, v, x
        sa = _am._deadzone(s, params[ApcParam.TH_DEADZONE])
        state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K], state[ApcState.TH_ETA] = _am._theta_update_robust(
            state[ApcState.TH_M], state[ApcState.TH_C], state[ApcState.TH_K], state[ApcState.TH_ETA], y1, y2, y3, sa,
            params[ApcParam.GG_M], params[ApcParam.GG_C], params[ApcParam.GG_K], params[ApcParam.GG_ETA], dt,
            params[ApcParam.M_MIN], params[ApcParam.M_MAX], -cmax, cmax, -kmax, kmax, params[ApcParam.ETA_MAX],
            params[ApcParam.TH_LEAK], params[ApcParam.TH_LEAK_ETA], params[ApcParam.TH0_M], params[ApcParam.TH0_C], params[ApcParam.TH0_K], params[ApcParam.TH0_ETA])
        # the Coulomb row (extension of Eq. 27): the same s_Δ, Y5 as in F_d, no leakage, box [0, F_c,max]
        state[ApcState.TH_FC] = _am._coulomb_update(state[ApcState.TH_FC], y5, sa, params[ApcParam.GG_FC], dt,
                                                    params[ApcParam.FC_MAX])

    # memories and diagnostics
    state[ApcState.INIT] = 0.0
    state[ApcState.X_PREV] = x
    state[ApcState.VF_Z1] = vz1
    state[ApcState.VF_Z2] = vz2
    state[ApcState.FD_PREV] = fd
    state[ApcState.DF_Z1] = dfz1
    state[ApcState.DF_Z2] = dfz2
    state[ApcState.V_EST] = v
    state[ApcState.S] = s
    state[ApcState.XT] = xt
    state[ApcState.V_D] = v_d
    state[ApcState.FD] = fd
    state[ApcState.DFD] = dfd
    state[ApcState.F1_D] = f1d
    state[ApcState.F2_D] = f2d
    state[ApcState.DF1_D] = df1d
    state[ApcState.DF2_D] = df2d
    state[ApcState.F1_ERR] = e1
    state[ApcState.F2_ERR] = e2
    state[ApcState.MD1] = md1
    state[ApcState.MD2] = md2
    state[ApcState.U1_RAW] = c1
    state[ApcState.U2_RAW] = c2
    state[ApcState.REGION1] = reg1
    state[ApcState.REGION2] = reg2
    state[ApcState.SAT1] = 1.0 if sat1 else 0.0
    state[ApcState.SAT2] = 1.0 if sat2 else 0.0
    if sat1:
        state[ApcState.SAT1_COUNT] += 1.0
    if sat2:
        state[ApcState.SAT2_COUNT] += 1.0
    state[ApcState.CAP1] = cap1
    state[ApcState.CAP2] = cap2
    state[ApcState.CAP1_COUNT] += cap1
    state[ApcState.CAP2_COUNT] += cap2
    state[ApcState.FAULT] = 0.0
    state[ApcState.T_LAST] = meas[Meas.T]


@kernel
def apc_lyapunov(state, params, truth):
    """Lyapunov candidate V of Eq. 17 at the last valid sample, J-equivalent.

    ``V = ½ m s² + Λ K x̃² + ½ Θ̃ᵀΓΘ̃ + ½Ω(f̃1² + f̃2²) + ½ B̃1ᵀΨB̃1 + ½ B̃2ᵀΨB̃2``

    with the weights implied by the gains for an ideal plant (Eq. 23, 27):
    ``Ω = G_fd/G_s``, ``Γ = G_Γ⁻¹``, ``Ψ = (G_s G_Ψ)⁻¹`` entrywise (the flow in
    volt-equivalents absorbs ``K_q``, so ``1/G_s = Ω γ R T K_q``). Entries with a zero
    gain are omitted (their estimate is frozen). Requires ``G_s > 0``. Θ̃ includes the Coulomb
    weight F̃_c (``truth[LyapunovTruth.FC]``) while its rate ``G_Γ[4,4]`` is positive.

    Parameters
    ----------
    truth : float64[N_TRUTH]
        True plant values (indices :class:`~pneuservo.control.apc_layout.LyapunovTruth`); ``truth[LT.V]`` the true velocity or NaN.
    """
    v = truth[LyapunovTruth.V]
    if not math.isfinite(v):
        v = state[ApcState.V_EST]
    lam = params[ApcParam.LAM]
    xt = state[ApcState.XT]
    s = (v - state[ApcState.V_D]) + lam * xt
    if int(state[ApcState.MODE]) != MODE_POSITION:
        s = 0.0
        xt = 0.0
    gs = params[ApcParam.GS]
    omega = params[ApcParam.GFD] / gs
    val = 0.5 * truth[LyapunovTruth.M] * s * s + lam * params[ApcParam.K] * xt * xt
    val += 0.5 * omega * (state[ApcState.F1_ERR] ** 2 + state[ApcState.F2_ERR] ** 2)
    for i in range(4):
        g = params[ApcParam.GG_M + i]
        if g > 0.0:
            d = state[ApcState.TH_M + i] - truth[LyapunovTruth.M + i]
            val += 0.5 * d * d / g
    g = params[ApcParam.GG_FC]
    if g > 0.0:
        d = state[ApcState.TH_FC] - truth[LyapunovTruth.FC]
        val += 0.5 * d * d / g
    for valve in range(2):
        for j in range(3):
            g = params[ApcParam.GPSI_B0 + j]
            if g > 0.0:
                d = state[ApcState.B0_1 + 3 * valve + j] - truth[LyapunovTruth.B0_1 + 3 * valve + j]
                val += 0.5 * d * d / (gs * g)
    return val
