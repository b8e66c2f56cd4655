"""The replay is pneuservo's open loop: the same readings as simulate_open_loop, block and single paths alike."""

import dataclasses

import numpy as np
import pytest

from identify.rigs import drawn_rig, log_of
from pneuservo.identify.excitation import free_programme, simulate_programme
from pneuservo.identify.replay import REST_SAMPLES, LogReplay, find_rests
from pneuservo.plant import Rig, default_rig
from pneuservo.sim.open_loop import simulate_open_loop


def sine_commands(n=3000, f=0.7):
    u1 = 5.0 + 1.2 * np.sin(2 * np.pi * f * np.arange(n) * 1e-3)
    return u1, 10.0 - u1


@pytest.mark.parametrize("blocked", [False, True])
def test_replay_reads_what_the_open_loop_measures(blocked):
    truth, _, _ = drawn_rig(31, 0)
    rig = dataclasses.replace(truth, mechanics=dataclasses.replace(truth.mechanics, blocked=blocked,
                                                                   blocked_position=truth.cylinder.stroke / 2))
    u1, u2 = sine_commands()
    res = simulate_open_loop(rig, u1, u2, 3.0, noise=False)
    rep = LogReplay(log_of(res, "sine", blocked), rig)
    rep.rests = []  # compare the plain replay
    variant = rep.rig_for(rig)
    again = simulate_open_loop(variant, u1, u2, 3.0, noise=False, x0=rep.initial_state(variant))
    single = rep.run([variant])[0]
    block = rep.run([variant] * 5)  # a vectorised block (three spare lanes)
    assert all(np.array_equal(single, b) for b in block)  # bit for bit
    meas = np.column_stack([again["x_meas"], again["p1_meas"], again["p2_meas"]])
    lsb = np.array([rig.sensors.position_lsb, rig.sensors.pressure_lsb, rig.sensors.pressure_lsb])
    assert np.all(np.abs(single - meas) <= 0.5 * lsb * (1 + 1e-9))  # the ADC's rounding is all that differs


@pytest.mark.parametrize("field, value", [("subsonic_index", 0.6), ("opening_shape", 0.8)])
def test_a_rig_that_cannot_join_a_block_runs_alone_with_the_same_numbers(field, value):
    rig = default_rig()
    other = dataclasses.replace(rig, valve_base=dataclasses.replace(rig.valve_base, **{field: value}))
    u1, u2 = sine_commands(2000)
    res = simulate_open_loop(rig, u1, u2, 2.0, seed=1)
    rep = LogReplay(log_of(res, "s", False), rig)
    mixed = rep.run([rig, other, rig, rig])
    assert np.array_equal(mixed[0], rep.run([rig])[0]) and np.array_equal(mixed[1], rep.run([other])[0])
    assert not np.allclose(mixed[0], mixed[1])


def test_the_readings_do_not_depend_on_how_many_threads_replay_them():
    # blocks of two delays and rigs alone, on one thread and on several: each run is computed as alone
    rig = default_rig()
    rigs = [dataclasses.replace(rig, valve_base=dataclasses.replace(rig.valve_base, subsonic_index=0.5 + 0.05 * i))
            for i in range(4)]
    rigs += [dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, coulomb_friction=1.5 + i,
                                                                    static_friction=1.5 + i)) for i in range(11)]
    u1, u2 = sine_commands(1500)
    rep = LogReplay(log_of(simulate_open_loop(rig, u1, u2, 1.5, seed=2), "s", False), rig)
    delays = [0, 2]
    one = [rep.run(rigs, delay=d, workers=1) for d in delays]
    for workers in (2, 5, None):
        assert all(np.array_equal(a, rep.run(rigs, delay=d, workers=workers), equal_nan=True)
                   for a, d in zip(one, delays))
    assert not np.array_equal(one[0], one[1])
    assert all(not np.array_equal(one[0][0], r) for r in one[0][1:])  # every rig its own run


def test_rests_put_the_replay_where_the_rod_stands_and_keep_the_gas_temperature():
    truth, start, seed = drawn_rig(31, 1)
    res = simulate_programme(truth, free_programme(start, short=True), seed=seed)
    log = log_of(res, "free", False)
    rests = find_rests(log, truth.sensors.position_lsb, truth.sensors.pressure_lsb)
    assert len(rests) >= 4 and all(r.sync - r.arrival >= REST_SAMPLES - 1 for r in rests)
    x = log.x
    for r in rests:  # the measured rod stood still before each synchronisation
        window = x[r.sync - REST_SAMPLES + 1:r.sync + 1]
        assert np.ptp(window) <= 1e-4 and r.position == pytest.approx(window.mean())
    rep = LogReplay(log, truth)
    full = next(r for r in rests if r.full)
    plant = Rig(truth)
    state = plant.initial_state(position=0.3 * truth.cylinder.stroke, p1=400e3, p2=300e3, temperature=250.0)
    sstate = np.zeros(12)
    before = plant.temperatures(state)
    rep.synchronise(plant, state, sstate, full)
    assert state[0] == pytest.approx(full.position) and state[1] == 0.0
    assert (state[2], state[3]) == (full.p1, full.p2)
    np.testing.assert_allclose(plant.temperatures(state), before, rtol=1e-12)
    # on the true rig the synchronised replay follows the measurement closely
    readings = rep.run([rep.rig_for(truth)])[0]
    use = ~rep.excluded()
    err = (readings - log.measured())[use]
    assert np.sqrt(np.nanmean(err[:, 0] ** 2)) < 0.002 * truth.cylinder.stroke


@pytest.mark.slow
def test_identify_fits_a_valve_opening_shape_back():
    """Logs of pneuservo's own rig with shaped openings (0.6 base, −0.4 rod, noise on), fitted from linear openings
    (and conductances 30 % off): the shapes come back within 0.02 (measured: 0.59996, −0.39965), the conductances within
1 %."""
    from identify.rigs import programme_logs
    from pneuservo.identify import identify

    rig = default_rig()
    truth = dataclasses.replace(rig, valve_base=dataclasses.replace(rig.valve_base, opening_shape=0.6),
                                valve_rod=dataclasses.replace(rig.valve_rod, opening_shape=-0.4))
    start = dataclasses.replace(rig, valve_base=dataclasses.replace(rig.valve_base,
                                                                    sonic_conductance=1.3 * rig.valve_base.sonic_conductance),
                                valve_rod=dataclasses.replace(rig.valve_rod,
                                                              sonic_conductance=0.7 * rig.valve_rod.sonic_conductance))
    logs = programme_logs(truth, start, noise_seed=5, short=True)
    fields = ("valve_base.sonic_conductance", "valve_rod.sonic_conductance", "valve_base.opening_shape",
              "valve_rod.opening_shape")
    ident = identify(logs, start, fit=fields, structure="basic")
    assert ident.values["valve_base.opening_shape"] == pytest.approx(0.6, abs=0.02)
    assert ident.values["valve_rod.opening_shape"] == pytest.approx(-0.4, abs=0.02)
    for side in ("valve_base", "valve_rod"):
        true_c = getattr(truth, side).sonic_conductance
        assert ident.values[f"{side}.sonic_conductance"] == pytest.approx(true_c, rel=0.01)
    assert ident.start_cost > 10 * ident.cost
