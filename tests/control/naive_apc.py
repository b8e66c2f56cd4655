"""Deliberately naive pure-Python reference of one controller sample (tests only).

Written from the equations in docs/controller.md, not from the kernel: plain floats,
dictionaries, no Numba. Used to check the compiled :func:`apc_step` to 1e-12.
"""

import math


def forward(u, b0, dn, dp, n):
    if u <= -dn:
        return b0 + u + (1 - 1 / n) * dn
    if u <= 0:
        return b0 + u**n / (n * dn ** (n - 1))
    if u <= dp:
        return b0 + u**n / (n * dp ** (n - 1))
    return b0 + u - (1 - 1 / n) * dp


def inverse(m, b0, dn, dp, n):
    y = m - b0
    if y <= -dn / n:
        return y - (1 - 1 / n) * dn, 0
    if y <= 0:
        return -((n * dn ** (n - 1) * (-y)) ** (1 / n)), 1
    if y <= dp / n:
        return (n * dp ** (n - 1) * y) ** (1 / n), 2
    return y + (1 - 1 / n) * dp, 3


def regressor(u, region, dn, dp, n, paper):
    if region == 0:
        return [u, 1.0, 1 - 1 / n, 0.0]
    if region == 3:
        return [u, 1.0, 0.0, -(1 - 1 / n)]
    if region == 1:
        q = u**n / (n * dn**n)
        return [0.0, 1.0, q if paper else -(n - 1) * q, 0.0]
    q = u**n / (n * dp**n)
    return [0.0, 1.0, 0.0, q if paper else -(n - 1) * q]


def iso_phi(pr, b):
    # ISO 6358 flow function, subsonic index 1/2 (docs/controller.md §11)
    if pr <= b:
        return 1.0
    if pr >= 1:
        return 0.0
    r = (pr - b) / (1 - b)
    return math.sqrt(1 - r * r)


def leak_path(pu, pd, b):
    # signed flow function of one path pu -> pd; reversed when pd > pu
    if pu >= pd:
        return pu * iso_phi(pd / pu, b)
    return -pd * iso_phi(pu / pd, b)


def leak_shape(p, ps, patm, b):
    # ℓ(p) = [path(p_s → p) − path(p → p_atm)] / p_s, p floored at 1 Pa
    p = max(p, 1.0)
    return (leak_path(ps, p, b) - leak_path(p, patm, b)) / ps


def clip(v, lo, hi):
    return min(max(v, lo), hi)


class NaiveAPC:
    """Same equations as the kernel, state in a dict. ``c`` holds constants from the packed params."""

    def __init__(self, c, est, flags):
        self.c = dict(c)
        self.est = dict(est)  # b0_1, dn_1, dp_1, b0_2, dn_2, dp_2, m, cc, k, eta (, fc)
        self.flags = dict(flags)  # b0, db, theta
        self.init = True
        self.x_prev = 0.0
        self.vz = [0.0, 0.0]
        self.fd_prev = 0.0
        self.dz = [0.0, 0.0]

    @staticmethod
    def biquad(x, co, z):
        b0, b1, b2, a1, a2 = co
        y = b0 * x + z[0]
        return y, [b1 * x - a1 * y + z[1], b2 * x - a2 * y]

    def step(self, mode, t, x, p1, p2, ref):
        c, e = self.c, self.est
        vals = [t, x, p1, p2]
        if not all(math.isfinite(v) for v in vals) or not (-c["xm"] <= x <= c["L"] + c["xm"]) or not (
            c["pmin"] <= p1 <= c["pmax"] and c["pmin"] <= p2 <= c["pmax"]
        ):
            self.init = True
            return 5.0, 5.0
        a1, a2, dt = c["a1"], c["a2"], c["dt"]
        f1, f2 = p1 * a1, p2 * a2
        if self.init:
            self.x_prev = x
            self.vz = [0.0, 0.0]
        v, self.vz = self.biquad((x - self.x_prev) / dt, c["vf"], self.vz)
        xc = clip(x, 0.0, c["L"])
        v1 = c["V01"] + a1 * xc
        v2 = c["V02"] + a2 * (c["L"] - xc)
        s = 0.0
        wdot = 0.0
        y5 = 0.0
        if mode == 2:
            f1d, f2d, df1d, df2d = ref["f1"], ref["f2"], ref["df1"], ref["df2"]
            fd = f1d - f2d - c["fatm"]
        else:
            if mode == 0:
                xt = x - ref["xd"]
                vt = v - ref["vd"]
                s = vt + c["lam"] * xt
                wdot = ref["ad"] - c["lam"] * vt
                # Coulomb entry Y5 = tanh(v/v_c) of the desired (ẋ_d) or the estimated velocity, weight F_c
                vc = c.get("vc", 5e-3)
                y5 = math.tanh((ref["vd"] if c.get("fc_desired", True) else v) / vc)
                fcoul = e.get("fc", 0.0) * y5
                fd = e["m"] * wdot + e["cc"] * v + e["k"] * x + e["eta"] + fcoul - c["K"] * s
                if c["dfd_model"]:
                    acc = (f1 - f2 - c["fatm"] - e["cc"] * v - e["k"] * x - e["eta"] - fcoul) / e["m"]
                    at = acc - ref["ad"]
                    dfd = -e["m"] * c["lam"] * at + e["cc"] * acc + e["k"] * v - c["K"] * (at + c["lam"] * vt)
                    # d/dt tanh(v/v_c) = (1 − tanh²)·v̇/v_c, v̇ = ẍ_d or the model's ẍ
                    dfd += e.get("fc", 0.0) * (1 - y5 * y5) * (ref["ad"] if c.get("fc_desired", True) else acc) / vc
                else:
                    if self.init:
                        self.dz = [0.0, 0.0]
                        raw = 0.0
                    else:
                        raw = (fd - self.fd_prev) / dt
                    dfd, self.dz = self.biquad(raw, c["df"], self.dz)
            else:
                fd, dfd = ref["fn"], ref["dfn"]
            fa = fd + c["fatm"]
            r = math.sqrt(fa**2 + c["eps"] ** 2)
            f1d = c["f0"] + (fa + r) / 2
            f2d = c["f0"] + (r - fa) / 2
            df1d = (1 + fa / r) / 2 * dfd
            df2d = (fa / r - 1) / 2 * dfd
        cap1 = f1d > c["f1max"]
        if cap1:
            f1d, df1d = c["f1max"], 0.0
        cap2 = f2d > c["f2max"]
        if cap2:
            f2d, df2d = c["f2max"], 0.0
        e1, e2 = f1 - f1d, f2 - f2d
        md1 = v1 / a1 * (-c["gf"] * e1 + c["gv"] * (a1 * v / v1) * f1 + c["gfd"] * df1d - c["gs"] * s)
        md2 = v2 / a2 * (-c["gf"] * e2 + c["gv"] * (-a2 * v / v2) * f2 + c["gfd"] * df2d + c["gs"] * s)
        n = c["n"]
        # leakage: constant b0 (Eq. 9, ℓ = 1) or b0·ℓ(p_i) (docs/controller.md §11)
        if c.get("leak") == "pressure":
            ell = [leak_shape(p1, c["ps"], c["patm"], c["leak_b"]), leak_shape(p2, c["ps"], c["patm"], c["leak_b"])]
        else:
            ell = [1.0, 1.0]
        bl1, bl2 = e["b0_1"] * ell[0], e["b0_2"] * ell[1]
        u1, r1 = inverse(md1, bl1, e["dn_1"], e["dp_1"], n)
        u2, r2 = inverse(md2, bl2, e["dn_2"], e["dp_2"], n)
        c1, c2 = 5 + u1, 5 + u2
        sat1, sat2 = not 0 <= c1 <= 10, not 0 <= c2 <= 10
        out = (clip(c1, 0, 10), clip(c2, 0, 10))
        gb0 = c["gpsi"][0] * self.flags["b0"]
        gdn = c["gpsi"][1] * self.flags["db"]
        gdp = c["gpsi"][2] * self.flags["db"]
        if c.get("ff"):  # regressor at the feed-forward flow (no force-error feedback)
            mf1 = v1 / a1 * (c["gv"] * (a1 * v / v1) * f1 + c["gfd"] * df1d)
            mf2 = v2 / a2 * (c["gv"] * (-a2 * v / v2) * f2 + c["gfd"] * df2d)
            ra1 = inverse(mf1, bl1, e["dn_1"], e["dp_1"], n)
            ra2 = inverse(mf2, bl2, e["dn_2"], e["dp_2"], n)
        else:
            ra1, ra2 = (u1, r1), (u2, r2)
        for i, ((u, reg), err, sat, av) in enumerate(((ra1, e1, sat1, a1 / v1), (ra2, e2, sat2, a2 / v2)), 1):
            if sat or not (self.flags["b0"] or self.flags["db"]):
                continue
            phi = regressor(u, reg, e[f"dn_{i}"], e[f"dp_{i}"], n, c["paper"])
            k = dt * av * err
            on = 0.0 if abs(err) < c.get("dz", 0.0) else 1.0  # robust dead zone on d_n, d_p
            # b0 regressor: ∂ṁ/∂b0 = ℓ(p_i) (1 for the constant law)
            e[f"b0_{i}"] = clip(e[f"b0_{i}"] + k * gb0 * phi[1] * ell[i - 1], -c["b0max"], c["b0max"])
            e[f"dn_{i}"] = clip(e[f"dn_{i}"] + k * gdn * on * phi[2], c["dmin"], c["dmax"])
            e[f"dp_{i}"] = clip(e[f"dp_{i}"] + k * gdp * on * phi[3], c["dmin"], c["dmax"])
        if mode == 0 and self.flags["theta"] and not (sat1 or sat2 or cap1 or cap2):
            g = c["ggam"]
            # update regressor: Y = [ẇ, ẋ, x, 1] (Eq. 27) or the desired Y_d = [ẍ_d, ẋ_d, x_d, 1]
            if c.get("th_desired"):
                y = [ref["ad"], ref["vd"], ref["xd"], 1.0]
            else:
                y = [wdot, v, x, 1.0]
            s0 = c.get("th_dz", 0.0)  # continuous dead zone on s
            sd = s - s0 if s > s0 else (s + s0 if s < -s0 else 0.0)
            sig = c.get("th_leak", 0.0)  # σ-modification towards the a-priori Θ0
            th0 = c.get("th0", [0.0, 0.0, 0.0, 0.0])
            e["m"] = clip(e["m"] - dt * g[0] * y[0] * sd - dt * sig * (e["m"] - th0[0]), c["mmin"], c["mmax"])
            e["cc"] = clip(e["cc"] - dt * g[1] * y[1] * sd - dt * sig * (e["cc"] - th0[1]), -c["cmax"], c["cmax"])
            e["k"] = clip(e["k"] - dt * g[2] * y[2] * sd - dt * sig * (e["k"] - th0[2]), -c["kmax"], c["kmax"])
            sig_eta = c.get("th_leak_eta", 0.0)
            e["eta"] = clip(e["eta"] - dt * g[3] * y[3] * sd - dt * sig_eta * (e["eta"] - th0[3]),
                            -c["etamax"], c["etamax"])
            if "fc" in e:  # the Coulomb row: no leakage, box [0, F_c,max]
                e["fc"] = clip(e["fc"] - dt * c.get("gfc", 0.0) * y5 * sd, 0.0, c["fcmax"])
        self.init = False
        self.x_prev = x
        self.fd_prev = fd
        return out
