"""RK4 integrator: against solve_ivp, 4th-order convergence, default accuracy, stability."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pneuservo.plant import Rig, RigState, default_rig, rig_step

SCALE_FLOOR = np.array([1e-3, 1e-2, 0, 0, 0, 0, 1, 1, 1, 1])


def _reference(rig, x0, inp, t_end):
    sol = solve_ivp(
        lambda t, y: rig.deriv(y, inp), (0.0, t_end), x0, method="DOP853",
        rtol=1e-13, atol=1e-13 * (np.abs(x0) + SCALE_FLOOR),
    )
    assert sol.success
    return sol.y[:, -1]


def _rk4(rig, x0, inp, h, t_end):
    x = x0.copy()
    rig_step(0.0, x, inp, rig.p, h, int(round(t_end / h)))
    return x


@pytest.fixture(scope="module")
def smooth_case():
    """Spools held part open, subsonic flow (b < pr < pr_lam), rod moving, no contact."""
    rp = default_rig()
    rig = Rig(dataclasses.replace(rp, mechanics=dataclasses.replace(rp.mechanics, payload_mass=0.9)))
    x0 = rig.initial_state(p1=300e3, p2=260e3, velocity=0.05)  # moving: σ(v/v_reg) is nearly flat
    # the rod chamber exhausts slowly enough to stay between 0.35·p_s and p_atm/0.35 (both its paths subsonic)
    x0[RigState.Z1], x0[RigState.Z2] = 1.5, -1.0
    inp = rig.inputs(6.5, 4.0)
    t_end = 0.01
    ref = _reference(rig, x0, inp, t_end)
    return rig, x0, inp, t_end, ref


def test_smooth_case_is_smooth(smooth_case):
    rig, x0, inp, t_end, ref = smooth_case
    # the chosen case stays inside one branch of every law (that is what makes it smooth)
    assert 0.35 < 300e3 / 620e3 and ref[RigState.P1] / 620e3 < 0.99
    # rod chamber: exhaust path subsonic at the start (highest p2), supply leak subsonic at the end (lowest)
    assert 101325 / 260e3 > 0.35 and 101325 / ref[RigState.P2] < 0.99 and ref[RigState.P2] / 620e3 > 0.35
    assert ref[RigState.P2] < 260e3
    assert 0.0 < ref[RigState.X] < rig.params.cylinder.stroke and ref[RigState.V] > 0


def test_rk4_error_falls_16x_per_halved_step(smooth_case):
    rig, x0, inp, t_end, ref = smooth_case
    errs = [np.abs(_rk4(rig, x0, inp, h, t_end) - ref) for h in (4e-4, 2e-4, 1e-4)]
    for idx in (RigState.X, RigState.P1, RigState.P2):
        r1 = errs[0][idx] / errs[1][idx]
        r2 = errs[1][idx] / errs[2][idx]
        assert 13.0 < r1 < 19.0 and 13.0 < r2 < 19.0, (RigState(idx).name, r1, r2)


def test_default_substep_accuracy_smooth(smooth_case):
    rig, x0, inp, t_end, ref = smooth_case
    assert rig.h == 1e-4
    err = np.abs(_rk4(rig, x0, inp, rig.h, t_end) - ref)
    assert err[RigState.X] < 1e-10       # m
    assert err[RigState.P1] < 1e-3 and err[RigState.P2] < 1e-3  # Pa


@pytest.mark.parametrize("blocked,t_end", [(True, 0.03), (False, 0.008)])
def test_default_substep_accuracy_full_step(blocked, t_end):
    # Stated accuracy: a near-full valve step (choked → subsonic → laminar band, spool
    # transient, friction breakaway from rest) at h = 1e-4 s stays within 1 Pa and
    # 0.5 µm of the reference: < 1 % / 5 % of a 12-bit ADC step (168 Pa, 12 µm).
    rp = default_rig()
    mech = dataclasses.replace(rp.mechanics, blocked=blocked, blocked_position=0.0)
    rig = Rig(dataclasses.replace(rp, mechanics=mech))
    x0 = rig.initial_state()
    inp = rig.inputs(9.5, 0.5)  # spool overshoot stays below the travel stop
    ref = _reference(rig, x0, inp, t_end)
    err = np.abs(_rk4(rig, x0, inp, rig.h, t_end) - ref)
    assert err[RigState.P1] < 1.0 and err[RigState.P2] < 1.0
    assert err[RigState.X] < 5e-7


@pytest.mark.parametrize("pr_lam,stable", [(0.99, True), (0.999, False)])
def test_laminar_band_stability_at_10_khz(pr_lam, stable):
    # Fully open valve into a 3 cm³ chamber at equilibrium: the pressure eigenvalue is
    # λ = n R T ρ_ANR C φ(pr_lam) / ((1 − pr_lam) V0); RK4 needs λh < 2.785.
    rp = default_rig()
    vb = dataclasses.replace(rp.valve_base, laminar_ratio=pr_lam)
    mech = dataclasses.replace(rp.mechanics, blocked=True, blocked_position=0.0)
    rp = dataclasses.replace(rp, valve_base=vb, mechanics=mech)
    rig = Rig(rp)
    x = rig.initial_state(p1=619e3)
    x[RigState.Z1] = 5.0
    inp = rig.inputs(10.0, 5.0)
    rig_step(0.0, x, inp, rig.p, 1e-5, 20000)  # settle with small steps
    eq = x[RigState.P1]
    # measured eigenvalue (finite-difference Jacobian of the (p1, m1) block)
    f0 = rig.deriv(x, inp)
    jac = np.zeros((2, 2))
    for col, j in enumerate((RigState.P1, RigState.M1)):
        d = x.copy()
        eps = 1e-7 * abs(x[j])
        d[j] += eps
        jac[:, col] = (rig.deriv(d, inp) - f0)[[RigState.P1, RigState.M1]] / eps
    lam_h = np.max(np.abs(np.linalg.eigvals(jac))) * rig.h
    assert lam_h == pytest.approx(rp.stiffness_estimates()["pressure_laminar"], rel=0.02)
    y = x.copy()
    y[RigState.P1] -= 2000.0
    rig_step(0.0, y, inp, rig.p, rig.h, 2000)
    if stable:
        assert lam_h < 2.785
        assert abs(y[RigState.P1] - eq) < 1.0
    else:
        assert lam_h > 2.785
        assert not abs(y[RigState.P1] - eq) < 1.0


def test_default_rig_modes_inside_rk4_region():
    est = default_rig().stiffness_estimates()
    assert all(v < 2.6 for v in est.values()), est
