"""Sensors: anti-alias filter vs scipy, ADC/DAC quantisation, saturation, seeded noise."""

import dataclasses

import numpy as np
import pytest
from scipy import signal

from pneuservo.layouts import Meas
from pneuservo.plant import (
    N_SENSOR_STATE,
    RigState,
    SensorParams,
    SensorState,
    dac_quantise,
    default_rig,
    draw_sensor_noise,
    sensors_init,
    sensors_sample,
    sensors_update,
)
from pneuservo.plant import sensors as sensors_module
from pneuservo.sim.open_loop import simulate_open_loop

SENS = SensorParams()
SP = SENS.pack(1e-4)


def test_sensor_kernel_state_indices_match_rig():
    assert (sensors_module._X, sensors_module._P1, sensors_module._P2) == (RigState.X, RigState.P1, RigState.P2)


def test_anti_alias_is_284_hz_butterworth():
    sos = SENS.filter_sos(1e-4)
    w, hresp = signal.sosfreqz(sos[None, :], worN=[0.0, 284.0], fs=1e4)
    assert abs(hresp[0]) == pytest.approx(1.0, abs=1e-12)
    assert 20 * np.log10(abs(hresp[1])) == pytest.approx(-3.01, abs=0.02)


def test_filter_kernel_matches_scipy_sosfilt():
    rng = np.random.default_rng(3)
    u = 300e3 + 50e3 * rng.standard_normal(500)
    x = np.zeros(10)
    x[RigState.X] = 0.0254
    x[RigState.P1] = u[0]
    x[RigState.P2] = 200e3
    ss = np.zeros(N_SENSOR_STATE)
    sensors_init(x, SP, 0.0, ss)
    out = np.empty_like(u)
    for k, uk in enumerate(u):
        x[RigState.P1] = uk
        sensors_update(x, SP, 1e-4, ss)
        out[k] = ss[SensorState.P1_Y]
    sos = SENS.filter_sos(1e-4)[None, :]
    ref, _ = signal.sosfilt(sos, u, zi=signal.sosfilt_zi(sos) * u[0])
    np.testing.assert_allclose(out, ref, rtol=1e-12)
    assert ss[SensorState.T] == pytest.approx(0.05)
    assert ss[SensorState.P2_Y] == pytest.approx(200e3)  # steady-state initialisation: no transient


def test_filter_rejects_other_substep():
    ss = np.zeros(N_SENSOR_STATE)
    with pytest.raises(ValueError):
        sensors_update(np.zeros(10), SP, 2e-4, ss)


def test_adc_quantisation_and_saturation():
    ss = np.zeros(N_SENSOR_STATE)
    x = np.zeros(10)
    x[RigState.X], x[RigState.P1], x[RigState.P2] = 0.0254, 300e3, 700e3  # p2 above the 690 kPa sensor range
    sensors_init(x, SP, 0.0, ss)
    meas = np.zeros(4)
    sensors_sample(ss, SP, np.zeros(3), meas)
    assert abs(meas[Meas.X] - 0.0254) <= SENS.position_lsb / 2
    assert abs(meas[Meas.P1] - 300e3) <= SENS.pressure_lsb / 2
    assert meas[Meas.P2] == 690e3
    assert ss[SensorState.SAT_P] == 1 and ss[SensorState.SAT_X] == 0
    # readings are on the 12-bit grid
    assert (meas[Meas.P1] / SENS.pressure_lsb) == pytest.approx(round(meas[Meas.P1] / SENS.pressure_lsb), abs=1e-6)
    assert SENS.pressure_lsb == pytest.approx(690e3 / 4095)


def test_potentiometer_linearity_bow():
    bowed = SensorParams(pot_linearity_error=0.01).pack(1e-4)
    ss = np.zeros(N_SENSOR_STATE)
    x = np.zeros(10)
    x[RigState.X], x[RigState.P1], x[RigState.P2] = 0.0254, 2e5, 2e5
    sensors_init(x, bowed, 0.0, ss)
    assert ss[SensorState.X_Y] - 0.0254 == pytest.approx(0.01 * 0.0508)  # peak at mid-stroke
    x[RigState.X] = 0.0
    sensors_init(x, bowed, 0.0, ss)
    assert ss[SensorState.X_Y] == pytest.approx(0.0, abs=1e-15)  # calibrated ends


def test_dac_12_bit():
    assert dac_quantise(0.0, SP) == 0.0 and dac_quantise(10.0, SP) == 10.0
    assert dac_quantise(12.0, SP) == 10.0 and dac_quantise(-1.0, SP) == 0.0
    assert abs(dac_quantise(5.0, SP) - 5.0) == pytest.approx(10.0 / 4095 / 2)  # 5 V is not a level
    u = np.linspace(0, 10, 1001)
    q = np.array([dac_quantise(v, SP) for v in u])
    assert np.max(np.abs(q - u)) <= 10.0 / 4095 / 2 + 1e-12


def test_same_seed_same_noise_different_seed_different():
    a = draw_sensor_noise(np.random.default_rng(7), SENS, 100)
    b = draw_sensor_noise(np.random.default_rng(7), SENS, 100)
    c = draw_sensor_noise(np.random.default_rng(8), SENS, 100)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a[:, 1].std() == pytest.approx(100.0, rel=0.3)
    rp = default_rig()
    r1 = simulate_open_loop(rp, 6.0, 4.0, 0.05, seed=1)
    r2 = simulate_open_loop(rp, 6.0, 4.0, 0.05, seed=1)
    r3 = simulate_open_loop(rp, 6.0, 4.0, 0.05, seed=2)
    np.testing.assert_array_equal(r1["p1_meas"], r2["p1_meas"])
    assert not np.array_equal(r1["p1_meas"], r3["p1_meas"])
    for name in ("x", "v", "p1", "p2", "m1", "m2", "z1", "z2"):
        np.testing.assert_array_equal(r1[name], r3[name])  # noise never touches the plant


def test_no_filter_option():
    sp = dataclasses.replace(SENS, filter_order=0).pack(1e-4)
    ss = np.zeros(N_SENSOR_STATE)
    x = np.zeros(10)
    x[RigState.P1] = 1e5
    sensors_init(x, sp, 0.0, ss)
    x[RigState.P1] = 3e5
    sensors_update(x, sp, 1e-4, ss)
    assert ss[SensorState.P1_Y] == 3e5


def test_noise_drawn_into_given_memory_is_the_same_noise():
    import numpy as np

    from pneuservo.plant import default_rig
    from pneuservo.plant.sensors import draw_sensor_noise

    sensors = default_rig().sensors
    fresh = draw_sensor_noise(np.random.default_rng(11), sensors, 500)
    out = np.full((500, 3), np.nan)
    given = draw_sensor_noise(np.random.default_rng(11), sensors, 500, out=out)
    assert given is out and np.array_equal(fresh, given)
    import pytest

    with pytest.raises(ValueError, match="C-contiguous"):
        draw_sensor_noise(np.random.default_rng(11), sensors, 500, out=np.empty((3, 500)).T)
