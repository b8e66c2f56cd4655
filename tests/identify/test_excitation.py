"""The recommended programmes: what they do, their files, their safety on rigs other than the default."""

import numpy as np
import pytest

from cli_runner import run_cli
from identify.rigs import drawn_rig
from pneuservo.identify.excitation import (
    FREE_LEVEL_LIMIT,
    Segment,
    blocked_programme,
    free_programme,
    impact_speeds,
    load_programme,
    recommended_programmes,
    simulate_programme,
)
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig


@pytest.mark.parametrize("short", [False, True])
def test_programmes_start_and_end_at_rest_and_excite_each_valve_alone(short):
    rig = default_rig()
    for pr in recommended_programmes(rig, short):
        u1, u2 = pr.commands(rig.control_period)
        assert len(u1) == round(pr.duration / rig.control_period)
        assert u1[0] == u2[0] == u1[-1] == u2[-1] == 5.0
        assert np.all((u1 >= 0) & (u1 <= 10) & (u2 >= 0) & (u2 <= 10))
        alone1 = (np.abs(u1 - 5) > 0.2) & (u2 == 5.0)
        alone2 = (np.abs(u2 - 5) > 0.2) & (u1 == 5.0)
        assert alone1.any() and alone2.any()
    blocked = blocked_programme(rig, short)
    u1, _ = blocked.commands()
    assert blocked.blocked and u1.max() == 10.0 and u1.min() == 0.0  # fully open to both sides
    free = free_programme(rig, short)
    u1, u2 = free.commands()
    assert not free.blocked and np.max(np.abs(u1 - 5)) <= FREE_LEVEL_LIMIT and np.max(np.abs(u2 - 5)) <= FREE_LEVEL_LIMIT


def test_programme_files_round_trip_and_bad_files_are_named(tmp_path):
    pr = free_programme()
    path = pr.save(tmp_path / "free.toml")
    back = load_programme(path)
    assert back == pr and np.array_equal(back.commands()[0], pr.commands()[0])
    with pytest.raises(FileExistsError):
        pr.save(path)
    text = path.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("u1 = 5.0", "u1 = 12.0", 1))
    with pytest.raises(ParameterError, match=r"segments\[0\]\.u1 = 12\.0 V: allowed range is \[0, 10\]"):
        load_programme(bad)
    bad.write_text(text.replace('kind = "valve_programme"', 'kind = "scenario"'))
    with pytest.raises(ParameterError, match="a programme file has kind"):
        load_programme(bad)
    with pytest.raises(ParameterError, match="leaves 0–10 V"):
        Segment("chirp", 1.0, u1=9.0, amplitude1=2.0)


def test_free_rod_levels_follow_the_rig_and_keep_impacts_moderate():
    """Designed on the starting rig, played on the true one (another bore, stroke, valves): the rod still
    crosses the stroke, and meets the stops below 1.5 m/s (about 0.5 m/s on the rig it was designed for)."""
    truth, start, seed = drawn_rig(32, 0)
    pr = free_programme(start)
    on_start = simulate_programme(start, pr, seed=seed)
    on_truth = simulate_programme(truth, pr, seed=seed)
    assert np.max(impact_speeds(on_start)) < 1.0
    assert np.max(impact_speeds(on_truth)) < 1.5
    for res, rig in ((on_start, start), (on_truth, truth)):
        assert res["x"].min() < 0.05 * rig.cylinder.stroke and res["x"].max() > 0.95 * rig.cylinder.stroke


@pytest.mark.parametrize("slower, refused", [(45.0, False), (55.0, True), (5e4, True)])
def test_a_rig_whose_valves_fill_it_too_slowly_is_refused_not_clamped(tmp_path, slower, refused):
    """Valves that fill the cylinder more than 50× slower than the paper's would need programmes that long (their
    holds were clamped to 50×, silently, and the free rod then stopped short of the stroke)."""
    conductance = default_rig().valve_base.sonic_conductance / slower
    (tmp_path / "rig.toml").write_text(f"[valve_base]\nsonic_conductance = {conductance}\n"
                                       f"[valve_rod]\nsonic_conductance = {conductance}\n")
    r = run_cli(["excitation", "--rig", tmp_path / "rig.toml", "--out", tmp_path / "exc"])
    if refused:
        assert r.exit_code == 2 and "designed for at most 50×" in r.stderr and "sonic_conductance" in r.stderr, r.output
        assert r.stderr.count("\n") == 1 and not (tmp_path / "exc").exists()
    else:
        assert r.exit_code == 0, r.output
