"""Scenarios: TOML round trip, the built-in catalogue, overrides, errors that name the key."""

import dataclasses

import pytest

from pneuservo.params import ParameterError
from pneuservo.sim.disturbances import DistColumn, Impacts, StepLoad, build_disturbance_table
from pneuservo.sim.references import SineRef
from pneuservo.sim.run import build_rig
from pneuservo.sim.scenario import (
    ControllerKind,
    Mode,
    Scenario,
    apply_overrides,
    builtin_scenario,
    builtin_scenario_names,
    load_scenario,
    resolve_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

PAPER_FIGURES = {f"Fig. {n}" for n in range(4, 18)}


def test_catalogue_covers_every_paper_figure():
    figs = {builtin_scenario(n).paper_figure for n in builtin_scenario_names()}
    assert figs == PAPER_FIGURES


@pytest.mark.parametrize("name", builtin_scenario_names())
def test_builtin_round_trips_through_toml_form(name):
    sc = builtin_scenario(name)
    assert scenario_from_dict(scenario_to_dict(sc)) == sc


def test_toml_file_round_trip(tmp_path):
    import tomli_w

    sc = Scenario(name="mine", duration=3.0, metrics_start=1.0, reference=SineRef(amplitude=0.01, offset=0.02),
                  disturbances=(Impacts(times=(1.5,)), StepLoad(time=2.0, force=-5.0)))
    path = tmp_path / "mine.toml"
    path.write_text(tomli_w.dumps(scenario_to_dict(sc)))
    assert load_scenario(path) == sc
    assert resolve_scenario(str(path)) == sc


@pytest.mark.parametrize(
    "override, message",
    [
        ("reference.freq=2", "reference.freq"),
        ("duration=-1", "duration"),
        ("mode=sideways", "mode"),
        ("reference.frequency='fast'", "frequency"),
        ("reference.kind='triangle'", "triangle"),
        ("controller='pi'", "controller"),
        ("nonsense=1", "nonsense"),
        ("metrics_start=50", "metrics_start"),
        ("novalue", "key=value"),
    ],
)
def test_bad_override_names_the_key(override, message):
    with pytest.raises(ParameterError, match=message):
        apply_overrides(builtin_scenario("position_adaptive"), [override])


@pytest.mark.parametrize("overrides, table", [
    (["baseline.lam=5"], "baseline"),  # the scenario's controller is the paper's
    (["controller='pid'", "apc.gains.k=5"], "apc"),
    (["apc.gains.k=5", "controller='smc'"], "apc"),  # in either order
])
def test_an_override_of_a_table_the_controller_never_reads_is_refused(overrides, table):
    with pytest.raises(ParameterError, match=rf"the \w+ controller would ignore it \(\[{table}\] is read by"):
        apply_overrides(builtin_scenario("position_adaptive"), overrides)
    # each controller's own table is taken
    assert apply_overrides(builtin_scenario("position_adaptive"), ["controller='smc'", "baseline.lam=5"]).baseline == {
        "lam": 5}
    assert apply_overrides(builtin_scenario("position_adaptive"), ["apc.gains.k=5"]).apc["gains"]["k"] == 5


def test_overrides_change_the_scenario():
    sc = apply_overrides(builtin_scenario("position_impacts"),
                         ["reference.frequency=2", "seed=9", "disturbances.0.amplitude=-10", "rig.mechanics.moving_mass=0.2"])
    assert sc.reference.frequency == 2.0 and sc.seed == 9
    assert sc.disturbances[0].amplitude == -10.0
    assert build_rig(sc).mechanics.moving_mass == 0.2


def test_bad_file_names_file_and_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nduraton = 3\n')
    with pytest.raises(ParameterError, match=r"bad\.toml.*duraton"):
        load_scenario(path)
    path.write_text("name = \n")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_scenario(path)
    with pytest.raises(ParameterError, match="no such scenario"):
        load_scenario(tmp_path / "missing.toml")


def test_bad_rig_override_is_reported_when_the_rig_is_built():
    sc = apply_overrides(builtin_scenario("position_adaptive"), ["rig.cylinder.stroke=-1"])
    with pytest.raises(ParameterError, match="stroke"):
        build_rig(sc)


@pytest.mark.parametrize("rig, dt", [({}, 0.002), ({"control_period": 2e-3}, 1e-3)])
def test_a_controller_period_other_than_the_rig_s_is_refused(rig, dt):
    """The controller integrates with ``dt`` once per control period: a ``dt`` from a gains file or ``--set`` that
    is not the rig's period made every run track worse, silently."""
    from pneuservo.sim.plan import prepare

    sc = builtin_scenario("position_adaptive").replace(duration=0.2, metrics_start=0.1, rig=rig)
    with pytest.raises(ParameterError) as info:
        prepare(sc.replace(apc={"settings": {"dt": dt}}))
    assert str(info.value).startswith(f"apc.settings.dt = {dt:g} s") and "control_period" in str(info.value)
    prepare(sc.replace(apc={"settings": {"dt": 0.002 if rig else 0.001}}))  # the rig's own period, written out


def test_baselines_only_in_position_mode():
    with pytest.raises(ParameterError, match="position"):
        dataclasses.replace(builtin_scenario("force_sine_1hz"), controller=ControllerKind.PID)


def test_force_modes_block_the_rod_and_weight_makes_it_vertical():
    assert build_rig(builtin_scenario("force_sine_1hz")).mechanics.blocked
    rig = build_rig(builtin_scenario("position_loaded"))
    assert rig.mechanics.orientation.value == "rod_down"
    assert rig.mechanics.payload_mass == pytest.approx(16.9 / 9.80665)
    assert builtin_scenario("position_loaded").mode is Mode.POSITION


def test_disturbance_table_columns():
    import numpy as np

    t = np.arange(0, 4, 1e-3)
    table = build_disturbance_table(t, (Impacts(times=(1.0,), amplitude=-40.0, width=0.02),
                                        StepLoad(time=2.0, force=-5.0)), 620e3)
    assert table[:, DistColumn.P_SUPPLY].min() == 620e3
    assert table[(t >= 1.0) & (t < 1.02), DistColumn.F_EXT].min() == pytest.approx(-40.0, rel=1e-3)
    assert np.all(table[(t > 1.03) & (t < 2.0), DistColumn.F_EXT] == 0.0)
    assert np.all(table[t >= 2.0, DistColumn.F_EXT] == -5.0)


def test_user_array_reference_from_toml_runs(tmp_path):
    import numpy as np

    from pneuservo.runs import run
    from pneuservo.sim.plan import prepare

    path = tmp_path / "arr.toml"
    path.write_text(
        'name = "arr"\nduration = 1.0\nmetrics_start = 0.2\ncalibration = "none"\n'
        '[reference]\nkind = "array"\ntime = [0.0, 0.25, 0.5, 0.75, 1.0]\n'
        'value = [0.02, 0.025, 0.03, 0.025, 0.02]\n'
    )
    sc = load_scenario(path)
    res = run(prepare(sc))
    assert np.isclose(res["x_d"][0], 0.02) and np.isclose(res["x_d"][500], 0.03)
    assert res.metadata["scenario"]["reference"]["value"][2] == 0.03


@pytest.mark.parametrize("override", ["disturbances.0=1", "reference.frequencies.9=2", "reference.frequencies.x=2"])
def test_bad_list_index_in_override_is_a_clear_error(override):
    with pytest.raises(ParameterError, match="not a valid list index"):
        apply_overrides(builtin_scenario("deadband_learning"), [override])


def test_too_short_a_run_is_a_clear_error():
    from pneuservo.sim.instance import instantiate
    from pneuservo.sim.plan import prepare

    sc = dataclasses.replace(builtin_scenario("position_adaptive"), duration=0.0004, metrics_start=0.0)
    with pytest.raises(ParameterError, match="at least two control samples"):
        instantiate(prepare(sc))
