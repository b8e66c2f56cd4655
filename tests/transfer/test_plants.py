"""The independent plants (rig_a, rig_b, rig_c) checked against physics, not against pneuservo."""

import math

import numpy as np
import pytest

from transfer import rig_a, rig_b, rig_c

RIGS = [rig_a, rig_b, rig_c]
IDS = ["A", "B", "C"]


def _run(plant, commands):
    """Apply each (u1, u2) of ``commands`` for one period; the true x and v after each period."""
    xs, vs = [], []
    for u1, u2 in commands:
        plant.write(u1, u2)
        xs.append(plant.state[0])
        vs.append(plant.state[1])
    return np.array(xs), np.array(vs)


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_centred_valves_without_leakage_hold_everything_still(module):
    plant = module.make_plant(leakage=0.0, seed=3)
    plant.reset(False)
    x0 = plant.state[0]
    _run(plant, [(5.0, 5.0)] * 500)
    assert abs(plant.state[0] - x0) < 1e-12
    assert abs(plant.state[1]) < 1e-12
    p1, p2 = plant.pressures()
    assert abs(p1 - 101325.0) < 1e-6 and abs(p2 - 101325.0) < 1e-6


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_centred_leaky_valves_barely_move_the_rod(module):
    plant = module.make_plant(seed=3)
    plant.reset(False)
    x0 = plant.state[0]
    xs, _ = _run(plant, [(5.0, 5.0)] * 500)
    assert np.max(np.abs(xs - x0)) < 1e-3  # friction holds the small leak imbalance (< 1 mm in 0.5 s)


@pytest.mark.parametrize("module", [rig_a, rig_c], ids=["A", "C"])
def test_chamber_mass_changes_by_the_integrated_valve_flow(module):
    plant = module.make_plant(seed=1)
    plant.reset(False)
    s = plant.state
    m0 = (s[module.M1], s[module.M2])
    rng = np.random.default_rng(0)
    commands = [(5 + 2.5 * math.sin(0.02 * k) + rng.normal(0, 0.3), 5 - 2.5 * math.sin(0.02 * k)) for k in range(400)]
    _run(plant, commands)
    for m, mi, start in ((module.M1, module.MI1, m0[0]), (module.M2, module.MI2, m0[1])):
        assert s[m] > 0
        assert s[m] - start == pytest.approx(s[mi], rel=1e-9, abs=1e-15)
        assert abs(s[mi]) > 1e-6  # the flows did something


def test_rig_a_shut_chambers_are_adiabatic_without_wall_heat():
    plant = rig_a.make_plant(leakage=0.0, heat_transfer=0.0, seed=1)
    plant.reset(False)
    s, p = plant.state, plant.params
    s[rig_a.V] = 0.4  # the rod moves on its two air springs
    invariant, xs = [], []
    for _ in range(100):
        plant.write(5.0, 5.0)
        xs.append(s[rig_a.X])
        p1, p2 = plant.pressures()
        v1 = p[rig_a.V01] + p[rig_a.A1] * s[rig_a.X]
        v2 = p[rig_a.V02] + p[rig_a.A2] * (p[rig_a.STROKE] - s[rig_a.X])
        invariant.append((p1 * v1**1.4, p2 * v2**1.4))
    inv = np.array(invariant)
    assert np.ptp(inv[:, 0]) / inv[0, 0] < 1e-8 and np.ptp(inv[:, 1]) / inv[0, 1] < 1e-8
    assert np.ptp(xs) > 0.5e-3  # the rod did move and compress the air


def test_rig_a_wall_heat_brings_compressed_air_back_to_the_wall_temperature():
    plant = rig_a.make_plant(leakage=0.0, seed=1)
    plant.reset(True)
    _run(plant, [(8.0, 5.0)] * 30)  # fill the base chamber: the air heats up
    t_hot = plant.state[rig_a.T1]
    _run(plant, [(5.0, 5.0)] * 3000)
    assert t_hot > rig_a.T_AMB + 10
    assert abs(plant.state[rig_a.T1] - rig_a.T_AMB) < 0.1 * (t_hot - rig_a.T_AMB)


def _energy_a(plant):
    s, p = plant.state, plant.params
    return (0.5 * p[rig_a.MASS] * s[rig_a.V] ** 2 + rig_a.CV * (s[rig_a.M1] * s[rig_a.T1] + s[rig_a.M2] * s[rig_a.T2])
            + rig_a.P_ATM * (p[rig_a.A1] - p[rig_a.A2]) * s[rig_a.X] + 0.5 * p[rig_a.SIGMA0] * s[rig_a.ZB] ** 2)


def _energy_c(plant):
    s, p = plant.state, plant.params
    p1, p2 = plant.pressures()
    v1 = p[rig_c.V01] + p[rig_c.A1] * s[rig_c.X]
    v2 = p[rig_c.V02] + p[rig_c.A2] * (p[rig_c.STROKE] - s[rig_c.X])
    return (0.5 * p[rig_c.MASS] * s[rig_c.V] ** 2 + (p1 * v1 + p2 * v2) / (p[rig_c.N_POLY] - 1.0)
            + rig_c.P_ATM * (p[rig_c.A1] - p[rig_c.A2]) * s[rig_c.X])


@pytest.mark.parametrize("module, energy", [(rig_a, _energy_a), (rig_c, _energy_c)], ids=["A", "C"])
def test_friction_never_adds_energy_to_a_coasting_rod(module, energy):
    opts = {"leakage": 0.0}
    if module is rig_a:
        opts["heat_transfer"] = 0.0
    plant = module.make_plant(**opts)
    plant.reset(False)
    plant.state[1] = 0.3
    energies = [energy(plant)]
    speeds = []
    for _ in range(300):
        plant.write(5.0, 5.0)
        energies.append(energy(plant))
        speeds.append(abs(plant.state[1]))
    e = np.array(energies)
    assert np.all(np.diff(e) <= 1e-9 * abs(e[0]))  # non-increasing up to round-off
    assert e[-1] < e[0] - 0.5 * 0.5 * plant.params[module.MASS] * 0.3**2  # most of the kinetic energy dissipated
    assert max(speeds[-50:]) < 0.3


def test_rig_b_friction_opposes_motion_and_a_coasting_rod_slows():
    p = rig_b.make_plant().params
    for v in np.linspace(-2, 2, 401):
        assert rig_b.friction_force(v, p) * v >= 0.0
    plant = rig_b.make_plant(leakage=0.0)
    plant.reset(False)
    plant.state[rig_b.V] = 0.3
    _, vs = _run(plant, [(5.0, 5.0)] * 300)
    assert np.max(np.abs(vs[-50:])) < 0.05


def test_rig_b_a_command_step_reaches_the_cylinder_port_no_earlier_than_the_transport_delay():
    for length in (1.5, 3.0):
        still = rig_b.make_plant(line_length=length, noise=False)
        stepped = rig_b.make_plant(line_length=length, noise=False)
        still.reset(False)
        stepped.reset(False)
        first = None
        for k in range(40):
            still.write(5.0, 5.0)
            stepped.write(8.0, 5.0)
            t = (k + 1) * still.period
            if first is None and abs(stepped.state[rig_b.P1] - still.state[rig_b.P1]) > 0.0:
                first = t
            if t <= stepped.delay:
                assert stepped.state[rig_b.P1] == still.state[rig_b.P1]
        assert stepped.delay == pytest.approx(length / 343.2, abs=5e-5)
        assert first is not None and stepped.delay < first < stepped.delay + 3e-3
        assert stepped.state[rig_b.P1] > still.state[rig_b.P1] + 50e3


def test_rig_b_supply_droops_under_flow_and_recovers():
    plant = rig_b.make_plant()
    plant.reset(False)
    p_set = plant.params[rig_b.P_SET]
    _run(plant, [(5.0, 5.0)] * 100)
    assert plant.state[rig_b.PS] > p_set - 5e3  # the leakage alone draws little
    lowest = p_set
    for _ in range(60):
        plant.write(10.0, 10.0)  # fill both chambers
        lowest = min(lowest, plant.state[rig_b.PS])
    assert lowest < p_set - 20e3
    _run(plant, [(5.0, 5.0)] * 400)
    assert plant.state[rig_b.PS] > p_set - 5e3


def test_rig_b_spool_play_swallows_small_command_changes():
    plant = rig_b.make_plant(backlash=0.04)
    plant.reset(True)
    _run(plant, [(5.015, 5.0)] * 50)  # inside the play: the spool stays centred
    assert abs(plant.state[rig_b.Z1]) < 1e-9
    _run(plant, [(6.0, 5.0)] * 50)
    assert plant.state[rig_b.Z1] == pytest.approx(1.0 - 0.02, abs=2e-3)
    _run(plant, [(5.97, 5.0)] * 50)  # reversing by less than the play leaves the spool where it was
    assert plant.state[rig_b.Z1] == pytest.approx(1.0 - 0.02, abs=2e-3)


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_a_clamped_rod_does_not_move_while_the_chambers_fill(module):
    plant = module.make_plant(seed=2)
    plant.reset(True)
    x0 = plant.state[0]
    xs, vs = _run(plant, [(8.0, 2.0)] * 200 + [(2.0, 8.0)] * 200)
    assert np.all(xs == x0) and np.all(vs == 0.0)
    assert x0 == pytest.approx(0.5 * plant.params[module.STROKE])
    plant.reset(True)
    _run(plant, [(9.0, 5.0)] * 300)
    assert plant.pressures()[0] > 300e3


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_measurements_are_quantised_noisy_and_in_range(module):
    plant = module.make_plant(seed=5)
    plant.reset(True)
    _run(plant, [(7.0, 4.0)] * 100)
    stroke = plant.params[module.STROKE]
    rows = np.array([plant.read() for _ in range(300)])
    for col, full in ((0, stroke), (1, 690e3), (2, 690e3)):
        codes = rows[:, col] / (full / 4095.0)
        assert np.allclose(codes, np.round(codes), atol=1e-6)
        assert np.all((rows[:, col] >= 0) & (rows[:, col] <= full))
    assert np.ptp(rows[:, 1]) > 0 and np.ptp(rows[:, 2]) > 0  # noise of about one LSB
    quiet = module.make_plant(noise=False)
    quiet.reset(True)
    assert len({quiet.read() for _ in range(20)}) == 1


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_a_large_step_slams_the_rod_to_each_end_stop_at_plausible_speed(module):
    plant = module.make_plant(seed=4)
    plant.reset(False)
    stroke = plant.params[module.STROKE]
    xs_out, vs_out = _run(plant, [(8.0, 2.0)] * 600)
    x_read_out = plant.read()[0]
    xs_in, vs_in = _run(plant, [(2.0, 8.0)] * 600)
    assert xs_out[-1] == pytest.approx(stroke, abs=0.5e-3)
    assert x_read_out == pytest.approx(stroke, abs=0.2e-3)
    assert xs_in[-1] == pytest.approx(0.0, abs=0.5e-3)
    speeds = np.abs(np.concatenate([vs_out, vs_in]))
    assert 0.1 < np.max(speeds) < 2.0


@pytest.mark.parametrize("module", RIGS, ids=IDS)
def test_a_payload_on_a_vertical_rod_sinks_onto_its_air_spring_and_a_step_load_pushes_it(module):
    for rod_down, sign in ((True, 1.0), (False, -1.0)):
        plant = module.make_plant(vertical=True, rod_down=rod_down, payload_mass=3.0, leakage=0.0)
        plant.reset(False)
        xs, vs = _run(plant, [(5.0, 5.0)] * 1500)
        assert sign * (xs[-1] - xs[0]) > 2e-3  # gravity along the rod compresses one chamber's air
        assert abs(vs[-1]) < 0.01  # and the air carries the weight
    plant = module.make_plant(step_load_time=0.2, step_load_force=-60.0, leakage=0.0)
    plant.reset(False)
    xs, _ = _run(plant, [(5.0, 5.0)] * 800)
    assert xs[198] == xs[0]
    assert xs[-1] < xs[0] - 2e-3
