"""On a rig with a cylinder's usual seal friction the adaptive Coulomb term lowers the 1 Hz error.

position_adaptive (1 Hz sine, shipped gains) on pneuservo's model of the paper's rig with the
Coulomb friction raised from 1 N to 8 N (the plants of tests/transfer have 6-16 N): without the
term η̂ chases the friction's sign change at each reversal and lags it (docs/tuning.md, "What
limits the 1 Hz figure"); with ``ggamma_fc`` > 0 the weight F_c of tanh(ẋ_d/v_c) carries it.
Measured: 2.33 % of the peak-to-peak without, 0.23 % with ``ggamma_fc = 1000`` N/m (F̂_c → 9.2 N),
chatter 0.017 → 0.003 V per sample.
"""

import numpy as np
import pytest

from pneuservo import prepare, run
from pneuservo.sim.scenario import apply_overrides, builtin_scenario
from pneuservo.tuning.objective import tuning_metrics

COULOMB_N = 8.0


def _run(ggamma_fc):
    sc = apply_overrides(builtin_scenario("position_adaptive"),
                         [f"rig.mechanics.coulomb_friction={COULOMB_N}", f"apc.gains.ggamma_fc={ggamma_fc}"])
    r = run(prepare(sc))
    m = tuning_metrics(r, sc)
    fc = np.asarray(r["theta_fc"])[np.asarray(r.t) >= sc.metrics_start]
    return m, fc


def test_adaptive_coulomb_term_lowers_the_1hz_error_on_a_high_friction_rig():
    without, fc0 = _run(0.0)
    with_term, fc = _run(1000.0)
    assert np.all(fc0 == 0.0)
    # the rig is friction-limited without the term (measured 2.33 %) ...
    assert without["rms_norm"] > 0.015
    # ... and the term takes most of it away (measured ratio 0.098) without more chatter (0.003 vs 0.017 V)
    assert with_term["rms_norm"] < 0.3 * without["rms_norm"]
    assert with_term["chatter"] <= without["chatter"]
    # F̂_c settles near the rig's Coulomb friction (measured mean 9.2 N for 8 N)
    assert 0.8 * COULOMB_N < fc.mean() < 1.5 * COULOMB_N
    assert with_term["finite"] and with_term["saturation"] == pytest.approx(0.0, abs=1e-3)
