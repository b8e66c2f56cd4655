"""Baseline controllers: anti-windup, deadband inverse, boundary layer, saturation, faults."""

import math

import numpy as np
import pytest

from pneuservo import dsp
from pneuservo.control.baselines import (
    PIDController,
    PIDDeadbandGains,
    PIDGains,
    PidState,
    SMCController,
    SMCGains,
    SmcState,
    build_baseline,
    deadband_inverse,
)
from pneuservo.params import ParameterError
from pneuservo.plant import RigParams

MID = 0.0254
P_EQ = 3.5e5


def test_antiwindup_bounds_the_integrator_under_sustained_saturation():
    g = PIDGains(kp=40.0, ki=400.0, kd=0.0, tracking_time=0.03)
    c = PIDController(g)
    e = 0.02  # rod held 20 mm short of the target: u = 0.8 V + I saturates
    for k in range(5000):
        u1, u2 = c.step(k * 1e-3, MID - e, P_EQ, P_EQ, MID)
        assert (u1 == 10.0 and u2 == 0.0) or k < 1000  # I ramps into saturation first
    integ = c.state[PidState.INTEG]
    # back-calculation steady state: Ki e + (u_sat − u_cmd)/T_t = 0 with u_cmd = Kp e + I
    i_ss = 5.0 + g.ki * e * g.tracking_time - g.kp * e
    assert integ == pytest.approx(i_ss, rel=1e-3)
    assert integ <= 5.0 + g.ki * e * g.tracking_time  # bounded by the limit plus Ki·e·T_t
    assert integ < 0.15 * g.ki * e * 5.0  # a plain integrator would be at 40 V
    # and it unwinds at once: an error of the other sign leaves saturation within 20 ms
    for k in range(20):
        u1, _ = c.step(5.0 + k * 1e-3, MID + 0.02, P_EQ, P_EQ, MID)
    assert u1 < 10.0


def test_antiwindup_is_not_active_without_saturation():
    c = PIDController(PIDGains(kp=1.0, ki=10.0, kd=0.0))
    for k in range(100):
        c.step(k * 1e-3, MID - 0.001, P_EQ, P_EQ, MID)
    assert c.state[PidState.INTEG] == pytest.approx(10.0 * 0.001 * 0.1, rel=1e-9)  # plain ∫ Ki e dt


@pytest.mark.parametrize("d_n, d_p, band", [(0.3, 0.5, 0.05), (0.45, 0.45, 0.0), (0.2, 0.6, 0.1)])
def test_deadband_inverse_jump_sizes_and_continuity(d_n, d_p, band):
    w = np.linspace(-2, 2, 40001)
    c = np.array([deadband_inverse(x, d_n, d_p, band) for x in w])
    out = np.abs(w) >= band
    np.testing.assert_allclose((c - w)[out & (w > 0)], d_p, atol=1e-12)
    np.testing.assert_allclose((c - w)[out & (w < 0)], -d_n, atol=1e-12)
    assert deadband_inverse(0.0, d_n, d_p, band) == 0.0
    if band > 0:  # continuous, and monotone
        assert np.max(np.abs(np.diff(c))) < (1 + max(d_n, d_p) / band) * (w[1] - w[0]) * 1.0001
        assert np.all(np.diff(c) > 0)


def test_pid_deadband_per_valve_jumps():
    g = PIDDeadbandGains(kp=10.0, ki=0.0, kd=0.0, deadband_negative=0.3, deadband_positive=0.5)
    c = PIDController(g)
    u1, u2 = c.step(0.0, MID - 0.02, P_EQ, P_EQ, MID)  # u = +0.2 V
    # valve 1 opens to supply: +d_p; valve 2 (command −u) opens to exhaust: −d_n
    assert u1 == pytest.approx(5.0 + 0.2 + 0.5)
    assert u2 == pytest.approx(5.0 - 0.2 - 0.3)
    c.reset()
    u1, u2 = c.step(0.0, MID + 0.02, P_EQ, P_EQ, MID)  # u = −0.2 V
    assert u1 == pytest.approx(5.0 - 0.2 - 0.3)
    assert u2 == pytest.approx(5.0 + 0.2 + 0.5)
    # plain PID: no jump, exactly antisymmetric
    p = PIDController(PIDGains(kp=10.0, ki=0.0, kd=0.0))
    u1, u2 = p.step(0.0, MID - 0.02, P_EQ, P_EQ, MID)
    assert (u1, u2) == pytest.approx((5.2, 4.8))


def _smc_sample(ctrl, x, x_d):
    ctrl.reset()  # fresh filters: v̂ = 0, no jerk, ∫e = 0
    cyl = ctrl.cylinder
    a1, a2 = cyl.area_base, cyl.area_rod
    p2 = (P_EQ * a1 - 101325.0 * (a1 - a2)) / a2  # zero net force: â = 0
    ctrl.step(0.0, x, P_EQ, p2, x_d)
    return ctrl.state[SmcState.S], ctrl.state[SmcState.U], ctrl.state[SmcState.U_EQ]


def test_smc_boundary_layer_is_continuous_and_saturates():
    g = SMCGains(lam=50.0, switching_gain=1.0, boundary_layer=20.0, deadband_negative=0.0, deadband_positive=0.0)
    c = SMCController(gains=g)
    offsets = np.linspace(-0.02, 0.02, 4001)  # s = 3λ²e spans ±φ several times
    s, u, ueq = np.array([_smc_sample(c, MID + d, MID) for d in offsets]).T
    sw = u - ueq
    np.testing.assert_allclose(sw, -g.switching_gain * np.clip(s / g.boundary_layer, -1, 1), atol=1e-12)
    assert s.min() < -3 * g.boundary_layer and s.max() > 3 * g.boundary_layer
    # Lipschitz in s: no jump anywhere, including at s = ±φ
    assert np.max(np.abs(np.diff(sw))) <= g.switching_gain / g.boundary_layer * np.max(np.abs(np.diff(s))) * 1.0001
    assert np.abs(sw).max() == pytest.approx(g.switching_gain)


@pytest.mark.parametrize("make", [
    lambda: PIDController(),
    lambda: PIDController(PIDDeadbandGains()),
    lambda: SMCController(),
])
def test_commands_saturate_to_0_10_volts(make):
    c = make()
    rng = np.random.default_rng(3)
    for k in range(400):
        x = rng.uniform(-0.01, 0.06)
        x_d = rng.uniform(-1.0, 1.0)
        p1, p2 = rng.uniform(1e5, 6.9e5, 2)
        u1, u2 = c.step(k * 1e-3, x, p1, p2, x_d, rng.normal(0, 10), rng.normal(0, 1e3))
        assert 0.0 <= u1 <= 10.0 and 0.0 <= u2 <= 10.0
    # the extremes are reached
    c.reset()
    assert c.step(0.0, 0.0, P_EQ, P_EQ, 10.0) == (10.0, 0.0)
    c.reset()
    assert c.step(0.0, 0.05, P_EQ, P_EQ, -10.0) == (0.0, 10.0)


@pytest.mark.parametrize("make, integ", [(lambda: PIDController(), PidState.INTEG), (lambda: SMCController(), SmcState.INTEG)])
@pytest.mark.parametrize("bad", ["x", "p1", "x_d", "a_d"])
def test_nan_input_gives_the_safe_command(make, integ, bad):
    c = make()
    for k in range(50):
        c.step(k * 1e-3, MID - 0.001, P_EQ, P_EQ, MID)
    before = c.state.copy()
    args = dict(t=0.05, x=MID, p1=P_EQ, p2=P_EQ, x_d=MID, v_d=0.0, a_d=0.0)
    args[bad] = math.nan
    assert c.step(**args) == (5.0, 5.0)
    fault = PidState.FAULT if integ is PidState.INTEG else SmcState.FAULT
    count = PidState.FAULT_COUNT if integ is PidState.INTEG else SmcState.FAULT_COUNT
    assert c.state[fault] == 1.0 and c.state[count] == 1.0
    assert c.state[integ] == before[integ]  # integrator untouched
    u1, u2 = c.step(0.051, MID - 0.001, P_EQ, P_EQ, MID)  # next valid sample recovers
    assert c.state[fault] == 0.0 and math.isfinite(u1) and (u1, u2) != (5.0, 5.0)


def test_velocity_estimate_is_the_filters_kernel():
    c = PIDController(PIDGains(kp=0.0, ki=0.0, kd=0.0, velocity_cutoff=100.0))
    coeffs = dsp.butter2_lowpass(100.0, 1e3)
    ref = dsp.BiquadFilter(coeffs)
    rng = np.random.default_rng(5)
    x = MID + np.cumsum(rng.normal(0, 1e-4, 300))
    for k in range(300):
        c.step(k * 1e-3, x[k], P_EQ, P_EQ, MID)
        want = ref((x[k] - x[k - 1]) / 1e-3 if k else 0.0)
        assert c.state[PidState.V_EST] == pytest.approx(want, abs=1e-12)


def test_gains_validation_and_builder():
    with pytest.raises(ParameterError, match="PIDGains.kp"):
        PIDGains(kp=-1.0)
    with pytest.raises(ParameterError, match="SMCGains.boundary_layer"):
        SMCGains(boundary_layer=0.0)
    with pytest.raises(ParameterError, match="unknown key 'kq'"):
        build_baseline("pid", RigParams(), {"kq": 1.0})
    with pytest.raises(ParameterError, match="baseline kind = 'lqr'"):
        build_baseline("lqr", RigParams(), {})
    c = build_baseline("pid_deadband", RigParams(), {"kp": 55.0})
    assert isinstance(c.gains, PIDDeadbandGains) and c.gains.kp == 55.0 and c.gains.deadband_positive == 0.38
    assert build_baseline("smc", RigParams(), {}).record_signals()[0][0] == "v_est"
    assert c.describe()["gains"]["kp"] == 55.0
