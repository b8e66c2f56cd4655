"""Rig-aware defaults: exactly the shipped values on the paper's rig, scaled by physics on others."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pneuservo.control import ApcGains, ApcSettings
from pneuservo.params import from_dict
from pneuservo.plant.rig_params import default_rig, load_rig
from pneuservo.sim.rig_defaults import (
    RIG_SCALED_SCENARIOS,
    calibration_scenario,
    payload_note,
    rig_gains,
    rig_scales,
    rig_scenario,
    rig_settings,
)
from pneuservo.sim.rig_sampling import RobustnessRanges, rig_from_sample, sample_rigs
from pneuservo.sim.scenario import Mode, builtin_scenario

ROOT = Path(__file__).resolve().parents[2]
RIG_FILES = sorted((ROOT / "examples" / "rigs").glob("*.toml"))
R = dataclasses.replace


def _rigs():
    d = default_rig()
    return {"paper": d, **{p.stem: load_rig(p) for p in RIG_FILES},
            "paper_cylinder_half_valve": R(d, valve_base=R(d.valve_base, sonic_conductance=1.33e-8),
                                           valve_rod=R(d.valve_rod, sonic_conductance=1.33e-8))}


def test_the_example_rigs_are_other_sizes():
    sizes = {p.stem: load_rig(p).cylinder for p in RIG_FILES}
    assert len(sizes) >= 2
    assert any(c.bore >= 0.04 and c.stroke >= 0.1 for c in sizes.values())  # the larger example rigs
    assert any(c.bore < default_rig().cylinder.bore and c.stroke < default_rig().cylinder.stroke for c in sizes.values())


def test_on_the_paper_rig_every_default_is_the_shipped_one():
    rig = default_rig()
    s = rig_scales(rig)
    assert all(v == 1.0 for v in dataclasses.asdict(s).values())
    assert rig_gains(rig) == ApcGains()
    st = ApcSettings()
    assert rig_settings(rig) == {"f0": st.f0, "split_eps": st.split_eps, "eta_max": st.eta_max, "m_init": st.m_init,
                                 "m_max": st.m_max}
    for name in RIG_SCALED_SCENARIOS:
        sc, moved = builtin_scenario(name), rig_scenario(builtin_scenario(name), rig)
        assert moved.reference == sc.reference and moved.disturbances == sc.disturbances
        assert from_dict(ApcGains, moved.apc["gains"]) == from_dict(ApcGains, sc.apc.get("gains", {}))
        assert dataclasses.replace(st, **moved.apc["settings"]) == dataclasses.replace(st, **sc.apc.get("settings", {}))
    assert calibration_scenario(rig).reference == builtin_scenario("deadband_learning").reference


def _omega(rig) -> float:
    """Pneumatic natural frequency at mid-stroke and half the supply pressure, written out (rad/s)."""
    c = rig.cylinder
    a1 = math.pi / 4 * c.bore**2
    a2 = a1 - math.pi / 4 * c.rod_diameter**2
    v1 = c.dead_volume_base + a1 * c.stroke / 2
    v2 = c.dead_volume_rod + a2 * c.stroke / 2
    k = 1.4 * 0.5 * rig.supply.pressure * (a1**2 / v1 + a2**2 / v2)
    return math.sqrt(k / (rig.mechanics.moving_mass + rig.mechanics.payload_mass))


@pytest.mark.parametrize("name", ["bore40_stroke100", "bore16_stroke30"])
def test_scales_follow_the_rig_geometry_and_mass(name):
    rig, paper = load_rig(ROOT / "examples" / "rigs" / f"{name}.toml"), default_rig()
    s = rig_scales(rig)
    rod_area = lambda r: math.pi / 4 * (r.cylinder.bore**2 - r.cylinder.rod_diameter**2)  # noqa: E731
    assert s.force == pytest.approx(rod_area(rig) / rod_area(paper), rel=1e-9)
    assert s.length == pytest.approx(rig.cylinder.stroke / paper.cylinder.stroke, rel=1e-12)
    assert s.mass == pytest.approx(rig.mechanics.moving_mass / paper.mechanics.moving_mass, rel=1e-12)
    assert s.omega == pytest.approx(_omega(rig) / _omega(paper), rel=1e-9)
    g, g0 = rig_gains(rig), ApcGains()
    assert g.g_s == pytest.approx(g0.g_s * s.force / s.length)
    assert g.gpsi_b0 == pytest.approx(g0.gpsi_b0 * s.volume_per_area / s.force)
    for name in ("g_f", "g_v", "g_fd", "k", "lam", "ggamma_m", "ggamma_c", "ggamma_k", "ggamma_eta"):
        assert getattr(g, name) == getattr(g0, name), name  # kept: measured better (rig_defaults docstring)
    st = rig_settings(rig)
    assert st["f0"] == pytest.approx(ApcSettings().f0 * s.force) and st["m_init"] == pytest.approx(rig.mechanics.moving_mass)


@pytest.mark.parametrize("name", list(_rigs()))
def test_calibration_programme_fits_the_rig(name):
    """The learning run's chamber-force references keep the paper's share of what the smaller chamber
    can push (a·p_s): 245 ± 67.5 N on the paper's 324 N, peak 96 %; the minimum force f0 too."""
    rig, paper = _rigs()[name], default_rig()

    def capacity(r):
        return min(r.cylinder.area_base, r.cylinder.area_rod) * r.supply.pressure

    sc = calibration_scenario(rig)
    peak = (sc.reference.offset + sc.reference.amplitude) / capacity(rig)
    low = (sc.reference.offset - sc.reference.amplitude) / capacity(rig)
    assert peak == pytest.approx((245.0 + 67.5) / capacity(paper), rel=1e-9) and peak < 1.0
    assert low == pytest.approx((245.0 - 67.5) / capacity(paper), rel=1e-9)
    assert sc.apc["settings"]["f0"] / capacity(rig) == pytest.approx(ApcSettings().f0 / capacity(paper), rel=1e-9)


@pytest.mark.parametrize("name", list(_rigs()))
def test_position_scenarios_keep_their_share_of_the_stroke(name):
    rig = _rigs()[name]
    L, L0 = rig.cylinder.stroke, default_rig().cylinder.stroke
    for n in RIG_SCALED_SCENARIOS:
        sc = builtin_scenario(n)
        if sc.mode is not Mode.POSITION:
            continue
        ref = rig_scenario(sc, rig).reference
        assert ref.offset / L == pytest.approx(sc.reference.offset / L0, rel=1e-12)
        assert ref.amplitude / L == pytest.approx(sc.reference.amplitude / L0, rel=1e-12)
        assert 0 < ref.offset - ref.amplitude and ref.offset + ref.amplitude < L


def test_a_scenario_file_keeps_its_reference_but_gets_the_rig_settings():
    rig = load_rig(RIG_FILES[0])
    sc = builtin_scenario("position_adaptive")
    kept = rig_scenario(sc, rig, move=False)
    assert kept.reference == sc.reference
    assert kept.apc["settings"]["f0"] == pytest.approx(rig_settings(rig)["f0"])


def test_ranges_around_the_paper_rig_are_the_study_defaults_and_move_with_the_rig():
    assert RobustnessRanges.around(default_rig()) == RobustnessRanges()
    big = load_rig(ROOT / "examples" / "rigs" / "bore40_stroke100.toml")
    r = RobustnessRanges.around(big)
    s = rig_scales(big)
    assert r.supply_pressure[0] < big.supply.pressure < r.supply_pressure[1]
    assert r.payload_mass == pytest.approx((0.0, 0.5 * s.mass))
    assert r.load_force == pytest.approx((-20 * s.force, 20 * s.force))
    assert r.coulomb_friction == pytest.approx((0.5 * 3.0, 3.0 * 3.0))  # factors of the rig's own 3 N
    samples = sample_rigs(50, seed=3, ranges=r)
    rigs = [rig_from_sample(x, base=big) for x in samples]
    assert all(x.cylinder == big.cylinder for x in rigs)  # the rig's size is kept; its uncertain parts vary
    overlaps = np.array([[x.valve_base.overlap_negative, x.valve_rod.overlap_positive] for x in rigs])
    assert overlaps.min() >= r.overlap[0] and overlaps.max() <= r.overlap[1]


def test_a_rig_lighter_than_the_mass_bound_gets_its_own_bound_and_runs():
    """m̂₀ follows the moving mass; on a rig whose m̂₀ falls below the shipped m_min (0.01 kg) m_min follows it
    down (a 2 g rod was refused with 'apc.settings.m_init = 0.002 kg: must lie in [m_min, m_max]')."""
    from pneuservo.runs import run
    from pneuservo.sim import prepare

    paper = default_rig()
    light = dataclasses.replace(paper, mechanics=dataclasses.replace(paper.mechanics, moving_mass=0.002,
                                                                      payload_mass=0.0))
    st = rig_settings(light)
    assert st["m_init"] == pytest.approx(ApcSettings().m_init * rig_scales(light).mass)
    assert st["m_min"] == st["m_init"] < ApcSettings().m_min
    assert "m_min" not in rig_settings(paper)  # every rig above the bound keeps the shipped m_min
    res = run(prepare("position_adaptive", rig=light, overrides=["duration=1.0", "metrics_start=0.5"]))
    assert np.all(np.isfinite(res["x"]))


def test_the_controller_starts_its_mass_estimate_at_the_rig_file_s_moving_mass_plus_payload():
    """m̂₀ (``m_init``, the value the σ-modification pulls m̂ back to) is the moving mass plus the payload the rig
    file states; a scenario's weight on a rig file without one is a load the controller learns (paper §4.3), so
    a set-up that carries a known payload says so in its rig file (docs/tuning.md, "More set-ups")."""
    rig = dataclasses.replace(default_rig(), cylinder=dataclasses.replace(default_rig().cylinder, bore=0.032))
    loaded = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, moving_mass=0.4, payload_mass=2.2))
    bare = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, moving_mass=0.4, payload_mass=0.0))
    scenario = builtin_scenario("position_loaded")
    assert rig_scenario(scenario, loaded).apc["settings"]["m_init"] == pytest.approx(2.6, rel=1e-12)
    assert rig_scenario(scenario, bare).apc["settings"]["m_init"] == pytest.approx(0.4, rel=1e-12)
    # the paper's rig keeps the shipped 0.1 kg under the paper's 16.9 N weight (its Fig. 12 experiment)
    assert rig_scenario(scenario, default_rig()).apc["settings"]["m_init"] == ApcSettings().m_init == 0.1


def test_a_weight_the_rig_file_does_not_state_as_its_payload_is_noted():
    rig = load_rig(ROOT / "examples" / "rigs" / "bore40_stroke100.toml")
    moved = rig_scenario(builtin_scenario("position_loaded"), rig)
    weight = next(d for d in moved.disturbances if d.kind == "weight").weight
    note = payload_note(moved, rig)
    assert f"payload_mass = {rig.mechanics.payload_mass:.3g} kg" in note and "A set-up that carries a payload" in note
    assert f"starts at {rig.mechanics.total_mass:.3g} kg" in note
    carrying = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, payload_mass=weight / 9.80665))
    assert payload_note(rig_scenario(builtin_scenario("position_loaded"), carrying), carrying) is None
    assert payload_note(rig_scenario(builtin_scenario("position_adaptive"), rig), rig) is None  # no weight hung
    pid = rig_scenario(builtin_scenario("position_loaded").replace(controller="pid"), rig)
    assert payload_note(pid, rig) is None  # a baseline has no mass estimate

