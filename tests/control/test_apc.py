"""AdaptiveController behaviour: bad input, saturation, flags, validation, API."""

import math

import numpy as np
import pytest

from pneuservo.control import MODE_CHAMBER_FORCE, SAFE_COMMAND, AdaptiveController, ApcGains, ApcSettings, ApcState
from pneuservo.params import ParameterError
from pneuservo.plant.cylinder import CylinderParams

L = CylinderParams().stroke


def _warm(ctrl, n=50):
    for k in range(n):
        t = k * 1e-3
        ctrl.step(t, L / 2 + 0.005 * math.sin(20 * t), 3e5 + 1e4 * math.sin(30 * t), 2.8e5, L / 2)


def _adapted(ctrl):
    return ctrl.state[ApcState.B0_1:ApcState.TH_ETA + 1].copy()


@pytest.mark.parametrize("bad", [
    dict(x=float("nan")), dict(x=float("inf")), dict(p1=float("nan")), dict(p2=-float("inf")),
    dict(t=float("nan")), dict(x=-0.02), dict(x=L + 0.02), dict(p1=-1.0), dict(p2=2e6), dict(x_d=float("nan")),
])
def test_bad_input_gives_safe_command_and_leaves_adapted_state(bad):
    ctrl = AdaptiveController()
    _warm(ctrl)
    before = _adapted(ctrl)
    args = dict(t=0.05, x=L / 2, p1=3e5, p2=2.8e5, x_d=L / 2)
    args.update(bad)
    u = ctrl.step(args["t"], args["x"], args["p1"], args["p2"], args["x_d"])
    assert u == (SAFE_COMMAND, SAFE_COMMAND)
    d = ctrl.diagnostics
    assert d["fault"] and d["fault_count"] == 1 and d["fault_code"] != 0
    np.testing.assert_array_equal(_adapted(ctrl), before)
    # resumes cleanly: velocity filter re-initialised (first valid sample gives v = 0)
    u = ctrl.step(0.051, L / 2 + 0.003, 3e5, 2.8e5, L / 2)
    d = ctrl.diagnostics
    assert not d["fault"] and d["fault_count"] == 1
    assert d["v_est"] == 0.0
    assert all(0.0 <= ui <= 10.0 and math.isfinite(ui) for ui in u)
    assert u != (SAFE_COMMAND, SAFE_COMMAND)


def test_bad_force_reference_is_a_fault():
    ctrl = AdaptiveController()
    assert ctrl.step_force(0.0, L / 2, 3e5, 3e5, float("nan"), 100.0) == (SAFE_COMMAND, SAFE_COMMAND)
    assert ctrl.diagnostics["fault"]
    assert ctrl.step_net_force(0.001, L / 2, 3e5, 3e5, 10.0, float("inf")) == (SAFE_COMMAND, SAFE_COMMAND)
    assert ctrl.diagnostics["fault_count"] == 2


def test_saturation_is_counted_and_pauses_that_valves_adaptation():
    # G_f pinned (not the shipped default): the test needs a command beyond 0 V for this error,
    # whatever force-error gain the tuning currently ships
    ctrl = AdaptiveController(gains=ApcGains(g_f=0.42, gpsi_b0=1.0, gpsi_dn=1.0, gpsi_dp=1.0))
    ctrl.mode = MODE_CHAMBER_FORCE
    ctrl.step_force(0.0, L / 2, 3e5, 3e5, 3e5 * ctrl.cylinder.area_base, 3e5 * ctrl.cylinder.area_rod)
    before = ctrl.deadband(1)
    # huge positive error on chamber 1 only: valve 1 saturates at 0 V, valve 2 does not
    u1, u2 = ctrl.step_force(0.001, L / 2, 9.5e5, 3e5, 50.0, 3e5 * ctrl.cylinder.area_rod + 2.0)
    d = ctrl.diagnostics
    assert u1 == 0.0 and d["saturated1"] and d["saturation_count1"] == 1
    assert not d["saturated2"] and d["saturation_count2"] == 0
    assert ctrl.deadband(1) == before
    assert d["u1_raw"] < 0.0


def test_force_cap_is_reported_and_respected():
    ctrl = AdaptiveController()
    ctrl.step_force(0.0, L / 2, 3e5, 3e5, 1e4, 100.0)
    d = ctrl.diagnostics
    assert d["capped1"] and d["cap_count1"] == 1
    assert d["f1_d"] == pytest.approx(ctrl.cylinder.area_base * (620e3 - 20e3))
    assert d["df1_d"] == 0.0


def test_flags_freeze_and_unfreeze_at_run_time():
    ctrl = AdaptiveController(gains=ApcGains(gpsi_b0=0.1, gpsi_dn=0.1, gpsi_dp=0.1))
    ctrl.freeze_deadband()
    ctrl.set_adaptation(b0=False, theta=False)
    assert ctrl.adaptation == {"b0": False, "deadband": False, "theta": False}
    before = _adapted(ctrl)
    _warm(ctrl, 200)
    np.testing.assert_array_equal(_adapted(ctrl), before)
    ctrl.unfreeze_deadband()
    ctrl.set_adaptation(b0=True, theta=True)
    _warm(ctrl, 200)
    after = _adapted(ctrl)
    # Θ: η (regressor 1) moves; m need not (its default update regressor ẍ_d is 0 in this warm-up)
    assert after[1] != before[1] and after[0] != before[0] and after[9] != before[9]


def test_b0_only_adaptation_keeps_boundaries():
    ctrl = AdaptiveController(gains=ApcGains(gpsi_b0=0.1, gpsi_dn=0.1, gpsi_dp=0.1))
    ctrl.freeze_deadband()
    d0 = ctrl.deadband(1)
    _warm(ctrl, 200)
    d1 = ctrl.deadband(1)
    assert d1[:2] == d0[:2] and d1[2] != d0[2]


@pytest.mark.parametrize("cls, kwargs, field", [
    (ApcGains, dict(k=-1.0), "ApcGains.k"),
    (ApcGains, dict(g_f=float("nan")), "ApcGains.g_f"),
    (ApcGains, dict(lam=0.0), "ApcGains.lam"),
    (ApcSettings, dict(spline_power=4), "ApcSettings.spline_power"),
    (ApcSettings, dict(regressor="magic"), "ApcSettings.regressor"),
    (ApcSettings, dict(dfd_method="guess"), "ApcSettings.dfd_method"),
    (ApcSettings, dict(d_min=1.0, d_max=0.5), "ApcSettings.d_min"),
    (ApcSettings, dict(d_n_init=3.0), "ApcSettings.d_n_init"),
    (ApcSettings, dict(m_min=0.0), "ApcSettings.m_min"),
    (ApcSettings, dict(velocity_cutoff=700.0), "ApcSettings.velocity_cutoff"),
    (ApcSettings, dict(dt=0.0), "ApcSettings.dt"),
    (ApcSettings, dict(theta_regressor="measured"), "ApcSettings.theta_regressor"),
    (ApcSettings, dict(theta_deadzone=-1e-3), "ApcSettings.theta_deadzone"),
    (ApcSettings, dict(theta_leakage=float("nan")), "ApcSettings.theta_leakage"),
])
def test_bad_gains_or_settings_are_rejected_naming_the_field(cls, kwargs, field):
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
        cls(**kwargs)


def test_f0_above_the_force_cap_is_rejected():
    with pytest.raises(ParameterError, match="ApcSettings.f0"):
        AdaptiveController(settings=ApcSettings(f0=400.0))


def test_setters_validate_and_accessors_report():
    ctrl = AdaptiveController()
    ctrl.set_deadband(2, 0.4, 0.6, 0.01)
    assert ctrl.deadband(2) == (0.4, 0.6, 0.01)
    with pytest.raises(ParameterError, match="d_n"):
        ctrl.set_deadband(1, 5.0, 0.5)
    with pytest.raises(ValueError, match="valve"):
        ctrl.deadband(3)
    ctrl.theta = [0.3, 10.0, 0.0, 1.0]
    np.testing.assert_array_equal(ctrl.theta, [0.3, 10.0, 0.0, 1.0])
    with pytest.raises(ParameterError):
        ctrl.theta = [0.0, 0.0, 0.0, 0.0]
    ctrl.reset(keep_deadband=True)
    assert ctrl.deadband(2) == (0.4, 0.6, 0.01)
    assert ctrl.theta[0] == ctrl.settings.m_init
    ctrl.reset()
    assert ctrl.deadband(2) == (0.45, 0.45, 0.0)


def test_kernel_path_equals_object_path():
    from pneuservo.control import apc_step
    from pneuservo.layouts import N_REF, Ref

    a, b = AdaptiveController(), AdaptiveController()
    meas, ref, out = np.zeros(4), np.zeros(N_REF), np.zeros(2)
    for k in range(100):
        t = k * 1e-3
        x = L / 2 + 0.01 * math.sin(10 * t)
        ua = a.step(t, x, 3e5, 2.9e5, L / 2, 0.0, 0.0)
        meas[:] = (t, x, 3e5, 2.9e5)
        ref[Ref.X_D] = L / 2
        apc_step(b.state, b.params, meas, ref, out)
        assert ua == (out[0], out[1])


def _drive(ctrl, start, n=50):
    out = []
    for k in range(start, start + n):
        t = k * 1e-3
        out.append(ctrl.step(t, L / 2 + 0.005 * math.sin(20 * t), 3e5 + 1e4 * math.sin(30 * t), 2.8e5, L / 2 + 0.002))
    return out


def test_state_is_one_block_in_two_views():
    from pneuservo.control.apc_layout import N_ADAPTED, N_DIAGNOSTIC, N_STATE

    ctrl = AdaptiveController()
    assert N_ADAPTED == ApcState.V_EST and N_ADAPTED + N_DIAGNOSTIC == N_STATE == ctrl.state.size
    assert np.shares_memory(ctrl.adapted_state, ctrl.state) and np.shares_memory(ctrl.diagnostic_state, ctrl.state)
    assert ctrl.adapted_state.size == N_ADAPTED and ctrl.diagnostic_state.size == N_DIAGNOSTIC
    ctrl.diagnostic_state[ApcState.FAULT_COUNT - N_ADAPTED] = 7.0  # the same memory the kernel writes
    assert ctrl.diagnostics["fault_count"] == 7


def test_snapshot_and_restore_touch_only_the_adapted_state_and_continue_the_same():
    from pneuservo.control.apc_layout import N_ADAPTED

    ctrl = AdaptiveController(gains=ApcGains(gpsi_b0=0.1, gpsi_dn=0.1, gpsi_dp=0.1))
    _warm(ctrl, 100)
    snap = ctrl.snapshot()
    assert snap.shape == (N_ADAPTED,) and not np.shares_memory(snap, ctrl.state)
    first = _drive(ctrl, 100)
    assert not np.array_equal(ctrl.adapted_state, snap)  # it adapted, filtered, moved on
    diag = ctrl.diagnostic_state.copy()
    ctrl.restore(snap)
    np.testing.assert_array_equal(ctrl.adapted_state, snap)
    np.testing.assert_array_equal(ctrl.diagnostic_state, diag)  # left alone
    # the same commands from the restored state although the diagnostics differ: nothing a
    # command depends on lies beyond N_ADAPTED
    assert _drive(ctrl, 100) == first
    assert ctrl.diagnostics["steps"] == diag[ApcState.STEPS - N_ADAPTED] + 50  # the counts went on
    with pytest.raises(ValueError, match="snapshot"):
        ctrl.restore(ctrl.state.copy())


def test_reset_re_initialises_the_adapted_state_only():
    from pneuservo.control.apc_config import init_state
    from pneuservo.control.apc_layout import N_ADAPTED

    ctrl = AdaptiveController(gains=ApcGains(gpsi_b0=0.1, gpsi_dn=0.1, gpsi_dp=0.1))
    _warm(ctrl, 100)
    diag = ctrl.diagnostic_state.copy()
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.adapted_state, init_state(ctrl.settings)[:N_ADAPTED])
    np.testing.assert_array_equal(ctrl.diagnostic_state, diag)
    fresh = AdaptiveController(gains=ctrl.gains)
    assert _drive(ctrl, 0) == _drive(fresh, 0)  # a reset controller commands as a new one


@pytest.mark.parametrize("field, index, codes", [
    ("regressor_at", "DB_REG_AT", {"command": "REG_AT_COMMAND", "feedforward": "REG_AT_FEEDFORWARD"}),
    ("theta_regressor", "TH_REG", {"actual": "THETA_REG_ACTUAL", "desired": "THETA_REG_DESIRED"}),
    ("leakage_model", "LEAK_MODEL", {"constant": "LEAK_CONSTANT", "pressure": "LEAK_PRESSURE"}),
    ("dfd_method", "DFD_METHOD", {"model": "DFD_MODEL", "difference": "DFD_DIFFERENCE"}),
])
def test_each_option_is_packed_as_the_named_code_the_kernel_compares_with(field, index, codes):
    from pneuservo.control import apc_layout
    from pneuservo.control.apc_config import pack_params
    from pneuservo.control.apc_layout import ApcParam

    packed = {}
    for choice, name in codes.items():
        p = pack_params(CylinderParams(), ApcGains(), ApcSettings(**{field: choice}))
        assert p[ApcParam[index]] == getattr(apc_layout, name)
        packed[choice] = p[ApcParam[index]]
    assert len(set(packed.values())) == len(codes)  # each choice its own code
