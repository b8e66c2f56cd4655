"""The search space (boxes, ``name=lo:hi``) and the gains file (what tune writes, --gains reads)."""

import math
from pathlib import Path

import pytest

from pneuservo.control import ApcGains
from pneuservo.control.gains_file import GainsFile, load_gains, save_gains
from pneuservo.files import OutputExistsError
from pneuservo.params import ParameterError
from pneuservo.plant.rig_params import default_rig, load_rig
from pneuservo.sim.scenario import builtin_scenario, with_gains
from pneuservo.tuning.space import (
    CONTROLLERS,
    Dimension,
    apply_dimensions,
    default_space,
    parse_dimension,
    values_to_overrides,
)
from pneuservo.tuning.tune import shipped_values, start_values

ROOT = Path(__file__).resolve().parents[2]
RIGS = [default_rig(), *(load_rig(p) for p in sorted((ROOT / "examples" / "rigs").glob("*.toml")))]


@pytest.mark.parametrize("controller", list(CONTROLLERS))
@pytest.mark.parametrize("rig", RIGS, ids=lambda r: f"bore{r.cylinder.bore * 1e3:.0f}mm")
def test_start_lies_inside_every_box(controller, rig):
    space = default_space(controller, rig)
    start = start_values(controller, rig, space)
    for d in space:
        assert d.lo < d.hi and (d.lo > 0 or not d.log)
        assert d.lo <= start[d.name] <= d.hi, d


def test_on_the_paper_rig_the_start_is_the_shipped_gains():
    rig = default_rig()
    space = default_space("apc", rig)
    assert start_values("apc", rig, space) == shipped_values("apc", space)
    g = ApcGains()
    assert shipped_values("apc", space) == {d.name: getattr(g, d.name) for d in space}


def test_force_loop_boxes_keep_the_structure_of_eq_23():
    """G_v/G_fd spans γ·[0.2, 5], G_f/G_fd the decay rates [10, 36] /s (ApcGains.from_physical; the upper end
    below the force loop's cliff, docs/tuning.md)."""
    box = {d.name: d for d in default_space("apc", default_rig())}
    assert box["g_v"].lo / box["g_fd"].lo == pytest.approx(1.4) and box["g_v"].hi / box["g_fd"].hi == pytest.approx(1.4)
    assert box["g_f"].lo / box["g_fd"].lo * 0.2 == pytest.approx(10.0)
    assert box["g_f"].hi / box["g_fd"].hi * 5.0 == pytest.approx(36.0)


@pytest.mark.parametrize("rig", RIGS, ids=lambda r: f"bore{r.cylinder.bore * 1e3:.0f}mm")
def test_coulomb_rate_box_is_linear_from_the_papers_controller(rig):
    """G_Γ[4,4] (ggamma_fc) searched linearly in [0, 10·G_Γ[3,3]]: its start, 0, is the paper's controller."""
    box = {d.name: d for d in default_space("apc", rig)}
    fc, eta = box["ggamma_fc"], box["ggamma_eta"]
    assert not fc.log and fc.lo == 0.0 and fc.hi == pytest.approx(eta.hi)
    assert start_values("apc", rig, tuple(box.values()))["ggamma_fc"] == 0.0


@pytest.mark.parametrize("text, words", [
    ("nope=1:2", ["'nope'", "not a tunable", "allowed", "k"]),
    ("k=5:1", ["low bound must be below"]),
    ("k=1:1", ["low bound must be below"]),
    ("k=a:2", ["must be numbers"]),
    ("k=1", ["expected name=lo:hi"]),
    ("k", ["expected name=lo:hi"]),
    ("k=1:2:cubic", ["expected name=lo:hi"]),
    ("k=-1:2", ["outside the allowed range of k"]),
    ("k=0:2", ["outside the allowed range of k (0, 1e+06]"]),
    ("k=nan:2", ["must be finite numbers"]),
    ("dt=0.002:0.004", ["'dt'", "not a tunable"]),  # the rig's control period, not a choice
])
def test_bad_dimensions_name_the_field(text, words):
    with pytest.raises(ParameterError) as exc:
        parse_dimension(text, "apc")
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_a_log_box_needs_a_positive_low_bound():
    with pytest.raises(ParameterError, match=r"log-uniform box needs lo > 0 \(write x=0:1:linear"):
        Dimension("x", "gains", 0, 1)


def test_dimensions_replace_or_extend_the_space():
    space = default_space("apc", default_rig())
    k = parse_dimension("k=1:20", "apc")
    theta = parse_dimension("theta_leakage=0.01:1:linear", "apc")
    out = apply_dimensions(space, [k, theta])
    names = [d.name for d in out]
    assert names.count("k") == 1 and "theta_leakage" in names and len(out) == len(space) + 1
    assert next(d for d in out if d.name == "k") == Dimension("k", "gains", 1.0, 20.0)
    over = values_to_overrides(out, {d.name: d.lo for d in out})
    assert over["apc"]["gains"]["k"] == 1.0 and over["apc"]["settings"]["theta_leakage"] == 0.01
    pid = values_to_overrides([parse_dimension("kp=10:100", "pid")], {"kp": 50.0})
    assert pid == {"apc": {}, "baseline": {"kp": 50.0}}
    with pytest.raises(ParameterError, match="--controller 'lqr'"):
        parse_dimension("k=1:2", "lqr")


def test_gains_file_round_trip_and_use(tmp_path):
    g = GainsFile.from_gains("apc", ApcGains(k=4.5), settings={"f0": 120.0}, note="test")
    path = save_gains(g, tmp_path / "gains.toml")
    back = load_gains(path)
    assert back == g
    sc = with_gains(builtin_scenario("position_adaptive"), back)
    assert sc.apc["gains"]["k"] == 4.5 and sc.apc["settings"]["f0"] == 120.0
    with pytest.raises(OutputExistsError):  # never replaced without overwrite
        save_gains(g, path)
    with pytest.raises(ParameterError, match="controller 'apc' but scenario 'position_adaptive' runs 'pid'"):
        with_gains(builtin_scenario("position_adaptive").replace(controller="pid"), back)


@pytest.mark.parametrize("body, words", [
    ('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n[gains]\nkk = 1.0\n', ["kk"]),
    ('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n[gains]\nk = -1.0\n', ["k", "-1"]),
    ('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n[gains]\nk = "x"\n', ["k"]),
    ('schema = "pneuservo.gains"\nschema_version = 2\ncontroller = "apc"\n', ["schema_version"]),
    ('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "lqr"\n', ["controller", "'lqr'"]),
    ('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "pid"\n[gains]\nk = 1.0\n', ["[baseline]"]),
    ('controller = "apc"\n', ["not a pneuservo gains file"]),
    ('this is = = not toml', ["invalid TOML"]),
])
def test_bad_gains_files_name_the_file_and_field(tmp_path, body, words):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ParameterError) as exc:
        load_gains(p)
    msg = str(exc.value)
    assert str(p) in msg or "gains file" in msg
    for w in words:
        assert w in msg, msg


def test_start_values_of_a_box_that_excludes_them_are_clipped_into_it():
    rig = default_rig()
    space = apply_dimensions(default_space("apc", rig), [parse_dimension("k=10:20", "apc")])
    assert start_values("apc", rig, space)["k"] == 10.0
    assert math.isclose(shipped_values("apc", space)["k"], ApcGains().k)


def test_the_tuned_gains_file_holds_what_every_run_of_the_study_used():
    """Settings the scenarios set alike are written; set differently, each scenario keeps its own."""
    import dataclasses
    from types import SimpleNamespace

    from pneuservo.params import deep_merge
    from pneuservo.sim.rig_defaults import rig_scenario
    from pneuservo.tuning.report import tuned_gains_file

    rig = load_rig(ROOT / "examples" / "rigs" / "bore40_stroke100.toml")
    base = builtin_scenario("position_adaptive")
    own = {"settings": {"f0": 30.0, "m_max": 5.0, "theta_leakage": 0.3}}
    a = rig_scenario(dataclasses.replace(base, apc=own), rig, move=False)
    b = rig_scenario(dataclasses.replace(base, apc=deep_merge(own, {"settings": {"f0": 40.0}})), rig, move=False)
    space = (Dimension("k", "gains", 0.1, 100.0),)
    result = SimpleNamespace(controller="apc", rig=rig, space=space, values={"tuned": {"k": 7.0}}, config=None,
                             objective=SimpleNamespace(scenarios=(a, b)), scenario_names=("a", "b"))
    g = tuned_gains_file(result)
    assert g.gains["k"] == 7.0 and g.settings["m_max"] == 5.0 and g.settings["theta_leakage"] == 0.3
    assert "f0" not in g.settings and "settings.f0" in g.note  # 30 in one run, 40 in the other
    for sc in (a, b):  # the file on each scenario: the gains and settings of the study's runs
        run = deep_merge(sc.apc, {"gains": {"k": 7.0}})
        assert with_gains(sc, g).apc == run


def test_the_gains_file_leaves_the_rig_scaled_settings_to_the_rig_it_runs_on():
    """The rig's own minimum force, split width, load bound and mass estimate are not written (a tuned one is):
    on the rig tuned on the file runs what the study judged, and on that rig carrying a payload its rig file
    states, the mass estimate starts at moving mass plus payload, not at the tuning rig's moving mass."""
    import dataclasses
    from types import SimpleNamespace

    from pneuservo.params import deep_merge
    from pneuservo.sim.rig_defaults import rig_scenario, rig_settings
    from pneuservo.tuning.report import tuned_gains_file

    rig = load_rig(ROOT / "examples" / "rigs" / "bore40_stroke100.toml")
    sc = rig_scenario(builtin_scenario("position_loaded"), rig)
    space = (Dimension("k", "gains", 0.1, 100.0), Dimension("split_eps", "settings", 1.0, 500.0))
    result = SimpleNamespace(controller="apc", rig=rig, space=space, values={"tuned": {"k": 7.0, "split_eps": 99.0}},
                             config=None, objective=SimpleNamespace(scenarios=(sc,)), scenario_names=("a",))
    g = tuned_gains_file(result)
    assert g.settings == {"split_eps": 99.0} and "left to each scenario" not in g.note
    assert with_gains(sc, g).apc == deep_merge(sc.apc, {"gains": {"k": 7.0}, "settings": {"split_eps": 99.0}})
    carrying = dataclasses.replace(rig, mechanics=dataclasses.replace(rig.mechanics, payload_mass=2.0))
    on_setup = with_gains(rig_scenario(builtin_scenario("position_loaded"), carrying), g)
    assert on_setup.apc["settings"]["m_init"] == pytest.approx(rig.mechanics.moving_mass + 2.0)
    assert on_setup.apc["settings"]["m_init"] == pytest.approx(rig_settings(carrying)["m_init"])
