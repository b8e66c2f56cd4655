"""Adaptation laws on ideal plants: deadband convergence, Lyapunov V, Θ convergence."""

import numba
import numpy as np

from pneuservo.control import MODE_CHAMBER_FORCE, AdaptiveController, ApcGains, ApcSettings
from pneuservo.control import adaptive_model as am
from pneuservo.layouts import N_REF, Ref

from . import ideal_plant as ip

B_TRUE = (0.05, 0.515, 0.354, -0.04, 0.389, 0.549)  # paper Eq. 32 boundaries, leakage offsets assumed


def _multisine(t, mean, amp, freqs, phase0):
    f = np.full_like(t, mean)
    df = np.zeros_like(t)
    for i, fr in enumerate(freqs):
        w = 2 * np.pi * fr
        f += amp * np.sin(w * t + phase0 + i)
        df += amp * w * np.cos(w * t + phase0 + i)
    return f, df


def _deadband_run(regressor, t_end=30.0):
    gains = ApcGains.from_physical(gpsi_b0=1e-2, gpsi_dn=3e-3, gpsi_dp=3e-3)
    # pure Eq. 29 law on the noise-free ideal plant: no robust dead zone (it would stop convergence short).
    # leakage_model="constant": the ideal plant's flow is K_q·forward(u; B_true) with a constant b0 (Eq. 9),
    # so this is specifically a test of the constant law converging on its own exact model structure
    ctrl = AdaptiveController(gains=gains, settings=ApcSettings(regressor=regressor, deadband_deadzone=0.0,
                                                                leakage_model="constant"))
    ctrl.mode = MODE_CHAMBER_FORCE
    t = np.arange(0.0, t_end, ctrl.settings.dt)
    freqs = (1.0, 2.3, 3.7, 5.0)  # persistently exciting: the flow sweeps all four regions
    f1, df1 = _multisine(t, 245.0, 33.75, freqs, 0.0)
    f2, df2 = _multisine(t, 220.0, 33.75, freqs, 0.5)
    refs = ip.chamber_force_refs(t, f1, f2, df1, df2)
    pp = ip.plant_params(blocked=True, b_true=B_TRUE)
    log = ip.simulate(ctrl, pp, refs, [ctrl.cylinder.stroke / 2, 0.0, 245.0, 220.0])
    return ctrl, log


def test_deadband_estimates_converge_to_truth():
    ctrl, log = _deadband_run("sensitivity")
    (dn1, dp1, b01), (dn2, dp2, b02) = ctrl.deadband(1), ctrl.deadband(2)
    est = np.array([b01, dn1, dp1, b02, dn2, dp2])
    true = np.array(B_TRUE)
    # started from d = 0.45 V, b0 = 0: boundaries within 5 % of the truth; b0 (whose true value
    # may be ~0, so a relative error means nothing) within 5 mV, 1 % of the deadband width
    np.testing.assert_allclose(est[[1, 2, 4, 5]], true[[1, 2, 4, 5]], rtol=0.05)
    np.testing.assert_allclose(est[[0, 3]], true[[0, 3]], atol=0.005)
    err = log[:, 2] - log[:, 7]
    assert np.sqrt(np.mean(err[-2000:] ** 2)) < 0.2 * np.sqrt(np.mean(err[:2000] ** 2))
    assert ctrl.diagnostics["saturation_count1"] == 0


def test_paper_regressor_misleads_the_boundaries():
    """Documents the sign decision: Eq. 15/29's spline entries push d the wrong way (docs §5)."""
    ctrl, _ = _deadband_run("paper")
    dn1, dp1, b01 = ctrl.deadband(1)
    assert abs(dp1 - B_TRUE[2]) > 0.1 or abs(dn1 - B_TRUE[1]) > 0.1


def test_lyapunov_function_does_not_increase():
    """Ideal plant meeting the proof's assumptions (exact model structure, consistent gains).

    Assumptions: chambers by Eq. 2 with flow = K_q·forward(u; B_true); rod by Eq. 5; exact
    measurements; gains ideal for the plant (Eq. 23); d_n, d_p already at the truth (the
    model is then linear in the remaining unknowns b0, Θ); no saturation or force caps.
    Ḟ_d by the unfiltered backward difference (the default model-based Ḟ_d uses the
    *estimated* acceleration, which the proof does not cover). Discretisation at dt = 1e-4 s
    with the unfiltered velocity; stated tolerance: no step increases V by more than 1e-6·V
    (observed: V strictly decreasing) and V falls by at least 10 % over 3 s.
    """
    gains = ApcGains.from_physical(gpsi_b0=1e-2, gpsi_dn=0.0, gpsi_dp=0.0,
                                   ggamma_m=2.0, ggamma_c=50.0, ggamma_k=1e4, ggamma_eta=500.0)
    dt = 1e-4
    # the paper's Eq. 27 exactly (Y in the update, no leakage): the proof's cancellation of
    # s·YΘ̃ needs Y itself; the shipped robust modifications (Y_d, σ) trade it for robustness
    settings = ApcSettings(dt=dt, velocity_cutoff=0.0, dfd_method="difference", dfd_cutoff=0.0,
                           d_n_init=0.45, d_p_init=0.45, theta_regressor="actual", theta_leakage=0.0,
                           leakage_model="constant")  # the proof's exact model structure: constant b0 (Eq. 9) as in the plant
    ctrl = AdaptiveController(gains=gains, settings=settings)
    L = ctrl.cylinder.stroke
    t = np.arange(0.0, 3.0, dt)
    A, w = 0.019, 2 * np.pi
    refs = np.zeros((len(t), N_REF))
    refs[:, Ref.X_D] = L / 2 + A * np.sin(w * t)
    refs[:, Ref.V_D] = A * w * np.cos(w * t)
    refs[:, Ref.A_D] = -A * w * w * np.sin(w * t)
    pp = ip.plant_params(m=0.3, c=15.0, k=0.0, eta=5.0, b_true=(0.02, 0.45, 0.45, -0.01, 0.45, 0.45))
    log = ip.simulate(ctrl, pp, refs, [L / 2, 0.0, 170.0, 110.0], n_sub=1)
    d = ctrl.diagnostics
    assert d["saturation_count1"] == d["saturation_count2"] == d["cap_count1"] == d["cap_count2"] == 0
    V = log[:, 6]
    dV = np.diff(V)
    assert np.all(dV <= 1e-6 * V[:-1])
    assert V[-1] < 0.9 * V[0]


@numba.njit
def _theta_loop(m, c, k, eta, lam, K, g, t_end, th0, desired=False, s0=0.0, sigma=0.0):
    dt, n_sub = 1e-3, 10
    h = dt / n_sub
    th = th0
    x, v = 0.02, 0.0
    w1, w2 = 2 * np.pi * 0.7, 2 * np.pi * 2.9
    a1, a2 = 0.012, 0.006
    for i in range(int(t_end / dt)):
        tk = i * dt
        # two frequencies about a non-zero mean: Y = [ẇ, ẋ, x, 1] is persistently exciting
        xd = 0.025 + a1 * np.sin(w1 * tk) + a2 * np.sin(w2 * tk + 1)
        vd = a1 * w1 * np.cos(w1 * tk) + a2 * w2 * np.cos(w2 * tk + 1)
        ad = -a1 * w1 * w1 * np.sin(w1 * tk) - a2 * w2 * w2 * np.sin(w2 * tk + 1)
        s, xt, w, wdot = am._sliding(x, v, xd, vd, ad, lam)
        F = am._desired_force(wdot, v, x, th[0], th[1], th[2], th[3], K, s)
        if desired or s0 > 0.0 or sigma > 0.0:  # the robust law (ApcSettings.theta_*)
            y = (ad, vd, xd) if desired else (wdot, v, x)
            th = am._theta_update_robust(th[0], th[1], th[2], th[3], y[0], y[1], y[2], am._deadzone(s, s0),
                                         g[0], g[1], g[2], g[3], dt, 0.01, 20.0, -1e3, 1e3, -1e5, 1e5, 500.0,
                                         sigma, sigma, th0[0], th0[1], th0[2], th0[3])
        else:
            th = am._theta_update(th[0], th[1], th[2], th[3], wdot, v, x, s, g[0], g[1], g[2], g[3], dt,
                                  0.01, 20.0, -1e3, 1e3, -1e5, 1e5, 500.0)
        for _ in range(n_sub):  # ideal force actuator: F held over the sample, semi-implicit Euler
            v += h * (F - c * v - k * x - eta) / m
            x += h * v
    return th


def test_theta_converges_on_ideal_second_order_plant():
    """Eq. 27 with the position loop on m ẍ + c ẋ + k x + η = F_d (ideal force actuator)."""
    true = (0.8, 12.0, 400.0, 7.0)
    # G_Γ balanced to the regressor magnitudes (ẇ ~ 1 m/s², ẋ ~ 0.1 m/s, x ~ 0.03 m, 1)
    th = _theta_loop(*true, 30.0, 20.0, (100.0, 1e4, 2e5, 100.0), 100.0, (0.2, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(th, true, rtol=0.02)


def test_theta_converges_with_the_desired_regressor():
    """The shipped update regressor Y_d = [ẍ_d, ẋ_d, x_d, 1] (Sadegh–Horowitz) also identifies Θ.

    σ-leakage and the dead zone are off here: on a noise-free ideal plant both only bias the
    estimates (leakage pulls towards Θ0, the dead zone stops adaptation short) — they exist
    for noise and unmodelled dynamics (docs/controller.md §10), which this plant has none of.
    """
    true = (0.8, 12.0, 400.0, 7.0)
    th = _theta_loop(*true, 30.0, 20.0, (100.0, 1e4, 2e5, 100.0), 100.0, (0.2, 0.0, 0.0, 0.0), True)
    np.testing.assert_allclose(th, true, rtol=0.02)


def test_theta_leakage_and_dead_zone_bound_the_bias():
    """σ-modification pulls towards Θ0 and the dead zone stops short, but only by a bounded amount."""
    true = (0.8, 12.0, 400.0, 7.0)
    th = _theta_loop(*true, 30.0, 20.0, (100.0, 1e4, 2e5, 100.0), 100.0, (0.2, 0.0, 0.0, 0.0), True, 1e-4, 0.01)
    assert np.all(np.isfinite(th))
    np.testing.assert_allclose(th, true, rtol=0.3)


def test_theta_projection_keeps_mass_positive_under_adversarial_noise():
    rng = np.random.default_rng(7)
    th = (0.1, 0.0, 0.0, 0.0)
    bounds = (0.01, 20.0, -1e3, 1e3, -1e5, 1e5, 500.0)
    for _ in range(5000):
        wdot, v, x, s = rng.standard_normal(4) * (1e3, 10, 1, 10)
        th = am.theta_update(th, wdot, v, x, s, (1e3, 1e3, 1e6, 1e4), 1e-3, bounds)
        assert 0.01 <= th[0] <= 20.0 and abs(th[1]) <= 1e3 and abs(th[2]) <= 1e5 and abs(th[3]) <= 500.0
