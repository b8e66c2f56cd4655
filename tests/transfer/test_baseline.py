"""Shipped gains on the independent plants, in a loop written here with pneuservo's public API only.

A sanity check that the plants are controllable by pneuservo's controllers as they ship: every
run finite, the error bounded (well below the reference's peak-to-peak). The figures are printed
(``pytest -s``); they are not thresholds of quality.
"""

import pytest

from transfer import baseline as bl
from transfer import rig_a, rig_b, rig_c


@pytest.mark.parametrize("module", [rig_a, rig_b, rig_c], ids=["A", "B", "C"])
@pytest.mark.parametrize("controller", ["pid", "apc"])
def test_shipped_gains_track_a_1hz_sine_on_an_independent_plant(module, controller):
    plant = module.make_plant(seed=11)
    ref = bl.Sine.for_stroke(plant.geometry["stroke"], 1.0)
    ctrl = bl.shipped_pid() if controller == "pid" else bl.shipped_apc(bl.cylinder_of(plant))
    fig = bl.track(plant, ctrl, ref, duration=4.0, window_start=2.0)
    print(f"rig {module.__name__[-1].upper()} {controller}: {fig}")
    peak_to_peak_mm = 2e3 * ref.amplitude
    assert fig["finite"]
    assert fig["rms_mm"] < 0.5 * peak_to_peak_mm
    assert fig["max_mm"] < peak_to_peak_mm
