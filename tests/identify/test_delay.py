"""The lines' transport delay in the replay and its grid search in the extended structure."""

import dataclasses

import numpy as np
import pytest

from pneuservo.identify.fields import (
    DEAD_VOLUME_FIELDS,
    DEFAULT_FIELDS,
    DELAY_FIELD,
    fit_fields,
    make_fields,
    with_transport_delay,
)
from pneuservo.identify.fit import FitSettings, identify
from pneuservo.identify.replay import LogReplay
from pneuservo.identify.report import fit_report
from pneuservo.layouts import RigInput
from pneuservo.params import ParameterError
from pneuservo.plant import default_rig
from pneuservo.plant.lines import LineParams

from .rigs import programme_logs

r_ = dataclasses.replace
#: pneuservo's own rig behind 4 ms of line (1.372 m at 343 m/s, 4 mm bore: 17.2 cm³ per chamber)
TRUTH = r_(default_rig(), lines=LineParams(length=0.004 * 343.0))


@pytest.fixture(scope="module")
def logs():
    assert TRUTH.line_delay_periods == 4
    return programme_logs(TRUTH, default_rig(), 11, short=True)


def test_replay_shifts_the_logged_commands_by_the_delay(logs):
    rep = LogReplay(logs[0], default_rig())
    shifted = rep.delayed_inputs(4)
    u = rep.inputs[:, RigInput.U1]
    assert np.array_equal(shifted[4:, RigInput.U1], u[:-4])
    assert np.all(shifted[:4, RigInput.U1] == u[0])  # the first samples take the first command
    assert np.array_equal(shifted[:, RigInput.F_EXT], rep.inputs[:, RigInput.F_EXT])
    assert rep.delayed_inputs(0) is rep.inputs


def test_replay_on_the_true_rig_needs_its_delay(logs):
    """The replay applies the rig's own delay (and the lines' volume through pack)."""
    for log in logs:
        rep = LogReplay(log, default_rig())
        rig = rep.rig_for(TRUTH)
        meas = log.measured()
        errors = {}
        for delay in (None, 0):
            out = rep.run([rig, rig, rig], delay=delay)[0]  # three lanes: the vectorised block
            alone = rep.run([rig], delay=delay)[0]
            assert np.allclose(out, alone, rtol=0, atol=1e-6 * np.abs(alone).max())
            use = np.isfinite(meas) & ~rep.excluded()[:, None]
            errors[delay] = np.sqrt(np.mean(((out - meas)[use[:, 1], 1]) ** 2))
        assert errors[None] < 0.5 * errors[0], (log.name, errors)
        assert errors[None] < 2e3  # Pa: noise and the ADC's steps


def test_a_transport_delay_written_to_a_rig_keeps_or_adds_the_chambers_volume():
    rig = r_(default_rig(), cylinder=r_(default_rig().cylinder, dead_volume_base=22e-6, dead_volume_rod=21e-6))
    # fitted dead volumes hold the lines' volume: a line of no volume of its own, the same chambers
    lined = with_transport_delay(rig, 4)
    assert lined.line_delay_periods == 4 and lined.lines.length == pytest.approx(4e-3 * 343.0)
    assert lined.lines.inner_diameter == 0.0 and np.array_equal(lined.pack(), rig.pack())
    with_line = r_(rig, lines=LineParams(length=0.5, inner_diameter=3e-3))
    moved = with_transport_delay(with_line, 4)
    assert moved.lines.volume == 0.0 and moved.dead_volumes == with_line.dead_volumes
    # known dead volumes (the cylinder's own): the line brings its own volume
    added = with_transport_delay(rig, 4, add_volume=True)
    assert added.cylinder == rig.cylinder and added.lines.inner_diameter == rig.lines.inner_diameter
    assert added.dead_volumes[0] == pytest.approx(22e-6 + 17.24e-6, rel=1e-3)
    assert with_transport_delay(rig, 0).lines.length == 0.0
    with pytest.raises(ParameterError, match="allowed range is"):
        with_transport_delay(rig, 51)


def test_lines_given_in_the_start_file_or_fixed_hold_the_delay():
    assert fit_fields({"lines.length"}).held[DELAY_FIELD] == "given in --start"
    assert fit_fields(fix=[DELAY_FIELD]).held[DELAY_FIELD] == "--fix"
    assert DELAY_FIELD not in fit_fields().held
    with pytest.raises(ParameterError, match="--fit lines.length: not fitted .*grid"):
        make_fields([DELAY_FIELD], default_rig())


def test_a_drooping_start_rig_needs_the_logged_supply(logs):
    log = dataclasses.replace(logs[0], p_supply=None)
    with pytest.raises(ParameterError, match="supply.droop"):
        LogReplay(log, r_(default_rig(), supply=r_(default_rig().supply, droop=1e6)))


@pytest.mark.slow
@pytest.mark.parametrize("holdout", [0.25, 0.0])
def test_the_extended_structure_finds_the_delay_of_own_rig_logs(logs, holdout):
    """With held-back data the delay is chosen on it; without, on the fitted cost after a short refit (at the
    basic solution alone the fitted cost prefers a shorter delay: the basic fields made up for part of it)."""
    settings = FitSettings(starts=4, refine=1, refine_evaluations=4, max_evaluations=10, extended_evaluations=6,
                           restarts=0, holdout=holdout)
    ident = identify(logs, default_rig(), settings=settings, structure="extended")
    assert ident.structure == "extended"
    assert ident.delay_periods == 4 and ident.rig.line_delay_periods == 4
    tried = {row["periods"]: row for row in ident.delay_search}
    refitted = sorted(d for d, row in tried.items() if "refitted_cost" in row)
    assert {3, 4, 5} <= set(refitted) and refitted == list(range(refitted[0], refitted[-1] + 1))  # a walk to 4
    key = "refitted_held_back_cost" if holdout else "refitted_cost"
    assert all(tried[4][key] < tried[d][key] for d in refitted if d != 4)
    report = fit_report(ident)
    extended = [row for row in report["structure"]["tried"] if row["name"] == "extended"][0]
    assert extended["transport_delay_periods"] == 4 and extended["transport_delay"] == pytest.approx(4e-3)
    assert "transport delay found: 4 control periods" in report["structure"]["reason"]
    # the fitted dead volumes hold the line's volume (20.2 cm³ each), the line none of its own
    assert ident.rig.dead_volumes[0] == pytest.approx(TRUTH.dead_volumes[0], rel=0.05)
    assert ident.rig.lines.length == pytest.approx(0.004 * 343.0) and ident.rig.lines.volume == 0.0


@pytest.mark.slow
def test_with_known_dead_volumes_the_found_line_brings_its_volume(logs):
    """The cylinder's dead volumes given (held): the candidates' lines carry the start's 4 mm bore, as the truth's."""
    fit = [name for name in DEFAULT_FIELDS if name not in DEAD_VOLUME_FIELDS]
    settings = FitSettings(starts=4, refine=1, refine_evaluations=4, max_evaluations=10, extended_evaluations=6,
                           restarts=0)
    ident = identify(logs, default_rig(), fit, settings=settings, structure="extended")
    assert ident.delay_periods == 4 and ident.rig.lines == TRUTH.lines
    assert ident.rig.cylinder.dead_volume_base == default_rig().cylinder.dead_volume_base
    assert ident.cost < 10.0 * ident.noise_floor
