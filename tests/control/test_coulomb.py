"""The Coulomb-friction entry of the regressor: Y5 = tanh(v/v_c), F_c ← Π(F_c − T G_Γ[4,4] Y5 s).

Numbers checked against hand-written numpy; with its default zero rate and zero initial value
the term changes no bit of the paper's controller.
"""

import math

import numpy as np
import pytest

from pneuservo.control import AdaptiveController, ApcGains, ApcSettings
from pneuservo.control.adaptive_model import coulomb_regressor, coulomb_update
from pneuservo.params import ParameterError


def test_regressor_is_the_smooth_sign_of_the_velocity():
    v = np.array([-0.2, -5e-3, -1e-3, 0.0, 2e-3, 5e-3, 0.05])
    v_c = 5e-3
    expected = (np.exp(v / v_c) - np.exp(-v / v_c)) / (np.exp(v / v_c) + np.exp(-v / v_c))
    got = np.array([coulomb_regressor(vi, v_c) for vi in v])
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-15)
    assert got[0] == pytest.approx(-1.0, abs=1e-15) and got[-1] == pytest.approx(1.0, abs=1e-8)  # a sign far from 0


@pytest.mark.parametrize("fc, y5, s, expected", [
    (4.0, 0.8, -0.01, 4.0 + 1e-3 * 2000.0 * 0.8 * 0.01),   # moving forward, lagging (s < 0): F_c grows
    (4.0, -0.8, -0.01, 4.0 - 1e-3 * 2000.0 * 0.8 * 0.01),  # moving back, behind (s < 0): F_c shrinks
    (0.005, 1.0, 0.01, 0.0),                               # would go negative: projected onto 0
    (9.99, 1.0, -0.01, 10.0),                              # would pass fc_max: projected onto it
])
def test_update_is_one_projected_euler_step(fc, y5, s, expected):
    assert coulomb_update(fc, y5, s, 2000.0, 1e-3, 10.0) == pytest.approx(expected, rel=1e-14)


def test_zero_rate_keeps_the_initial_value():
    assert coulomb_update(3.5, 0.9, -0.2, 0.0, 1e-3, 10.0) == 3.5


def _commands(settings, gains=None, n=3000):
    ctrl = AdaptiveController(gains=gains, settings=settings)
    L = ctrl.cylinder.stroke
    rng = np.random.default_rng(7)
    out = np.empty((n, 2))
    for k in range(n):
        t = k * 1e-3
        x = L / 2 + 0.018 * math.sin(2 * math.pi * t) + 2e-5 * rng.standard_normal()
        p1 = 3e5 + 5e4 * math.sin(2 * math.pi * t + 0.3)
        p2 = 3e5 - 5e4 * math.sin(2 * math.pi * t + 0.3)
        w = 2 * math.pi
        out[k] = ctrl.step(t, x, p1, p2, L / 2 + 0.019 * math.sin(w * t), 0.019 * w * math.cos(w * t),
                           -0.019 * w * w * math.sin(w * t))
    return out, ctrl


@pytest.mark.parametrize("fc_settings", [dict(fc_velocity="actual"), dict(fc_velocity_scale=1e-4, fc_max=1.0)])
def test_zero_rate_and_zero_initial_value_change_no_bit(fc_settings):
    """With ggamma_fc = 0 and fc_init = 0 the other Coulomb settings do not matter: F_c·Y5 adds ±0."""
    ref, _ = _commands(ApcSettings())
    got, ctrl = _commands(ApcSettings(**fc_settings))
    assert np.array_equal(ref, got)
    assert ctrl.coulomb_friction == 0.0


def test_adapting_coulomb_term_changes_the_commands():
    ref, _ = _commands(ApcSettings())
    got, ctrl = _commands(ApcSettings(), gains=ApcGains(ggamma_fc=3000.0))
    assert not np.array_equal(ref, got)
    assert ctrl.coulomb_friction > 0.0


def test_fixed_initial_value_is_a_feedforward():
    """ggamma_fc = 0 with fc_init > 0: F_c stays at fc_init and F_d gains fc_init·tanh(ẋ_d/v_c) (Eq. 21 + F_c·Y5)."""
    v_d, v_c = 0.012, 5e-3
    f_d = []
    for fc_init in (0.0, 4.0):
        ctrl = AdaptiveController(settings=ApcSettings(fc_init=fc_init, fc_velocity_scale=v_c))
        ctrl.step(0.0, 0.025, 3e5, 3e5, 0.0254, v_d, 0.3)
        assert ctrl.coulomb_friction == fc_init
        f_d.append(ctrl.diagnostics["f_d"])
    assert f_d[1] - f_d[0] == pytest.approx(4.0 * np.tanh(v_d / v_c), rel=1e-12)


def test_initial_value_outside_the_box_is_refused():
    with pytest.raises(ParameterError, match="fc_init"):
        ApcSettings(fc_init=20.0, fc_max=10.0)
    with pytest.raises(ParameterError, match="fc_init"):
        ApcSettings(fc_init=-1.0)
