"""The compiled controller step equals a naive pure-Python reference to 1e-12.

The options of the step are run in sets that hold every combination of the levels of any three options
(:func:`covering_rows`), not all 96 sets: each set compares 1500 samples against the slow reference.
"""

import itertools
import math

import numpy as np
import pytest

from pneuservo.control import (
    MODE_CHAMBER_FORCE,
    MODE_NET_FORCE,
    MODE_POSITION,
    AdaptiveController,
    ApcGains,
    ApcParam,
    ApcSettings,
    ApcState,
)

from .naive_apc import NaiveAPC


def _naive_from(ctrl):
    p, s = ctrl.params, ctrl.state
    c = dict(
        dt=p[ApcParam.DT], a1=p[ApcParam.A1], a2=p[ApcParam.A2], L=p[ApcParam.L], V01=p[ApcParam.V01], V02=p[ApcParam.V02], fatm=p[ApcParam.F_ATM],
        gf=p[ApcParam.GF], gv=p[ApcParam.GV], gfd=p[ApcParam.GFD], gs=p[ApcParam.GS], K=p[ApcParam.K], lam=p[ApcParam.LAM],
        gpsi=[p[ApcParam.GPSI_B0], p[ApcParam.GPSI_DN], p[ApcParam.GPSI_DP]],
        ggam=[p[ApcParam.GG_M], p[ApcParam.GG_C], p[ApcParam.GG_K], p[ApcParam.GG_ETA]], n=int(p[ApcParam.POWER]),
        paper=p[ApcParam.REGRESSOR] == 1, dmin=p[ApcParam.D_MIN], dmax=p[ApcParam.D_MAX], b0max=p[ApcParam.B0_MAX],
        mmin=p[ApcParam.M_MIN], mmax=p[ApcParam.M_MAX], cmax=p[ApcParam.C_MAX], kmax=p[ApcParam.K_MAX], etamax=p[ApcParam.ETA_MAX],
        f0=p[ApcParam.F0], eps=p[ApcParam.EPS], f1max=p[ApcParam.F1_MAX], f2max=p[ApcParam.F2_MAX], xm=p[ApcParam.X_MARGIN],
        pmin=p[ApcParam.P_MIN], pmax=p[ApcParam.P_MAX], vf=list(p[ApcParam.VF_B0:ApcParam.VF_A2 + 1]), df=list(p[ApcParam.DF_B0:ApcParam.DF_A2 + 1]),
        dfd_model=p[ApcParam.DFD_METHOD] == 0, dz=p[ApcParam.DB_DEADZONE], ff=p[ApcParam.DB_REG_AT] == 1,
        th_desired=p[ApcParam.TH_REG] == 1, th_dz=p[ApcParam.TH_DEADZONE], th_leak=p[ApcParam.TH_LEAK], th_leak_eta=p[ApcParam.TH_LEAK_ETA],
        th0=[p[ApcParam.TH0_M], p[ApcParam.TH0_C], p[ApcParam.TH0_K], p[ApcParam.TH0_ETA]],
        leak={0.0: "constant", 1.0: "pressure"}[p[ApcParam.LEAK_MODEL]], leak_b=p[ApcParam.LEAK_B], ps=p[ApcParam.P_SUPPLY],
        gfc=p[ApcParam.GG_FC], vc=p[ApcParam.FC_VC], fcmax=p[ApcParam.FC_MAX], fc_desired=p[ApcParam.FC_REG] == 1,
        patm=101325.0,  # atmospheric pressure, Pa (not read from the package)
    )
    names = ["b0_1", "dn_1", "dp_1", "b0_2", "dn_2", "dp_2", "m", "cc", "k", "eta", "fc"]
    est = {k: float(s[ApcState.B0_1 + i]) for i, k in enumerate(names)}
    flags = {"b0": s[ApcState.ADAPT_B0], "db": s[ApcState.ADAPT_DB], "theta": s[ApcState.ADAPT_THETA]}
    return NaiveAPC(c, est, flags), names


def _est(ctrl):
    return ctrl.state[ApcState.B0_1:ApcState.TH_FC + 1]


THETA_ROBUST = (
    dict(theta_regressor="actual", theta_deadzone=0.0, theta_leakage=0.0),  # Eq. 27 as printed
    dict(theta_regressor="desired", theta_deadzone=2e-3, theta_leakage=0.5, theta_leakage_eta=0.3, m_init=0.3, c_init=2.0,
         k_init=-5.0, eta_init=1.0),  # every robust modification on, non-zero a-priori Θ0
)
#: the controller's option levels the reference covers (the regressor's point and the dead zone go together)
OPTION_LEVELS = (("constant", "pressure"), (3, 5, 9), ("sensitivity", "paper"), ("model", "difference"),
                 (("command", 1.5), ("feedforward", 0.0)), (0, 1))


def _triples(row: tuple) -> set:
    return {((i, row[i]), (j, row[j]), (k, row[k])) for i, j, k in itertools.combinations(range(len(row)), 3)}


def covering_rows(levels=OPTION_LEVELS) -> list[tuple]:
    """Level indices of option sets in which every combination of the levels of any three options occurs (a strength-3
    covering array, built greedily from the full factorial in its order: 18 sets of the 96)."""
    full = list(itertools.product(*(range(len(lv)) for lv in levels)))
    need = set().union(*(_triples(r) for r in full))
    rows = []
    while need:
        best = max(full, key=lambda r: len(_triples(r) & need))
        rows.append(best)
        need -= _triples(best)
    return rows


def test_the_option_sets_cover_every_three_way_combination_of_levels():
    rows = covering_rows()
    full = itertools.product(*(range(len(lv)) for lv in OPTION_LEVELS))
    assert set().union(*(_triples(r) for r in rows)) == set().union(*(_triples(r) for r in full))
    assert len(rows) < 24  # a quarter of the 96 or fewer


@pytest.mark.parametrize("leakage_model, power, regressor, dfd_method, regressor_at, deadzone, theta_robust", [
    (lk, pw, rg, dfd, *at_dz, THETA_ROBUST[th])
    for lk, pw, rg, dfd, at_dz, th in ([lv[i] for lv, i in zip(OPTION_LEVELS, row)] for row in covering_rows())])
def test_compiled_step_equals_naive_reference(leakage_model, power, regressor, dfd_method, regressor_at, deadzone,
                                              theta_robust):
    # large adaptation gains so the estimates move visibly within a short run
    gains = ApcGains(gpsi_b0=0.5, gpsi_dn=0.3, gpsi_dp=0.3, ggamma_m=50.0, ggamma_c=500.0, ggamma_k=1e5, ggamma_eta=5e3)
    settings = ApcSettings(spline_power=power, regressor=regressor, dfd_method=dfd_method,
                           regressor_at=regressor_at, deadband_deadzone=deadzone, leakage_model=leakage_model,
                           **theta_robust)
    _compare_with_naive(AdaptiveController(gains=gains, settings=settings), seed=1234 + power)


@pytest.mark.parametrize("dfd_method", ["model", "difference"])
@pytest.mark.parametrize("fc_velocity", ["desired", "actual"])
def test_compiled_coulomb_term_equals_naive_reference(dfd_method, fc_velocity):
    """The Coulomb entry Y5 = tanh(v/v_c) with an adapting F_c (its projection onto [0, fc_max] reached)."""
    gains = ApcGains(gpsi_b0=0.5, gpsi_dn=0.3, gpsi_dp=0.3, ggamma_m=50.0, ggamma_c=500.0, ggamma_k=1e5, ggamma_eta=5e3,
                     ggamma_fc=4e3)
    settings = ApcSettings(dfd_method=dfd_method, fc_velocity=fc_velocity, fc_init=3.0, fc_max=6.0,
                           fc_velocity_scale=0.01, theta_deadzone=1e-3)
    ctrl = _compare_with_naive(AdaptiveController(gains=gains, settings=settings), seed=99)
    assert ctrl.coulomb_friction != 3.0  # it adapted


def _close(got: float, want: float) -> bool:
    """``got == pytest.approx(want, rel=1e-12, abs=1e-12)``, written out: this test compares 1500 samples of every
    estimate, and approx's per-call overhead was two thirds of its time."""
    return bool(got == want or abs(got - want) <= max(1e-12 * abs(want), 1e-12))


def _compare_with_naive(ctrl, seed):
    """Step ``ctrl`` and the naive reference through 1500 samples of all three modes; compare each sample."""
    rng = np.random.default_rng(seed)
    naive, names = _naive_from(ctrl)
    L = ctrl.cylinder.stroke
    modes = [MODE_POSITION, MODE_NET_FORCE, MODE_CHAMBER_FORCE]
    seen_regions = set()
    n_sat = 0
    for k in range(1500):
        mode = modes[(k // 100) % 3]
        t = k * 1e-3
        x = L / 2 + 0.02 * math.sin(7 * t) + 1e-4 * rng.standard_normal()
        p1 = 3e5 + 1.5e5 * math.sin(11 * t) + 2e3 * rng.standard_normal()
        p2 = 3e5 + 1.5e5 * math.cos(5 * t) + 2e3 * rng.standard_normal()
        # excursions above the supply (leak paths reversed) and below atmosphere (ℓ > 1 branch)
        if k % 37 == 5:
            p1 = 7.2e5
        if k % 41 == 7:
            p2 = 0.6e5
        if k in (400, 401, 1000):
            x = float("nan")  # faults and resumption are part of the comparison
        ref = dict(xd=L / 2 + 0.015 * math.sin(3 * t), vd=0.045 * math.cos(3 * t), ad=-0.135 * math.sin(3 * t),
                   f1=200 + 180 * math.sin(4 * t), f2=180 + 150 * math.cos(4 * t), df1=720 * math.cos(4 * t),
                   df2=-600 * math.sin(4 * t), fn=300 * math.sin(2 * t), dfn=600 * math.cos(2 * t))
        if mode == MODE_POSITION:
            u = ctrl.step(t, x, p1, p2, ref["xd"], ref["vd"], ref["ad"])
        elif mode == MODE_NET_FORCE:
            u = ctrl.step_net_force(t, x, p1, p2, ref["fn"], ref["dfn"])
        else:
            u = ctrl.step_force(t, x, p1, p2, ref["f1"], ref["f2"], ref["df1"], ref["df2"])
        un = naive.step(mode, t, x, p1, p2, ref)
        assert _close(u[0], un[0]) and _close(u[1], un[1]), (k, u, un)
        est = _est(ctrl)
        for i, name in enumerate(names):
            assert _close(est[i], naive.est[name]), (k, name, est[i], naive.est[name])
            # Continue both from the compiled estimates: with the paper regressor at n = 3 and these large
            # gains the trajectory is ill-conditioned (q ∝ |y|/d in regions B, C with d near d_min); the
            # 1-ulp differences of u**n (here) vs repeated multiplication (kernel) grew ~1e4× within
            # 100 samples under the pressure-shaped leak. Each sample is still compared from identical states.
            naive.est[name] = float(est[i])
        if not ctrl.diagnostics["fault"]:
            seen_regions.add(ctrl.diagnostics["region1"])
            n_sat += ctrl.diagnostics["saturated1"] + ctrl.diagnostics["saturated2"]
    # the comparison exercised every region and saturation
    assert seen_regions == set("ABCD")
    assert n_sat > 0
    assert ctrl.diagnostics["fault_count"] == 3
    return ctrl
