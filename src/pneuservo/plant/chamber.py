"""Chamber thermodynamics: paper Eq. 2 generalised by the energy balance.

Each chamber holds an ideal gas with pressure ``p`` and mass ``m`` as states. With the
mass inflow ``w`` and the enthalpy inflow (divided by c_p) ``e = Σ q·T_upstream``:

    dm/dt = w
    dp/dt = (n R / V) · e − n p V̇ / V,        T = p V / (m R)

For n = γ = 1.4 this is the exact adiabatic energy balance of an ideal gas (inflow at
the supply temperature, outflow at the chamber temperature); with T = T_s everywhere it
reduces to paper Eq. 2, ṗ = (γ R T_s / V) ṁ − γ p V̇ / V. A polytropic exponent
1 ≤ n < γ is the usual lumped way to represent heat exchange with the walls.
With the valves closed and no leakage, m is conserved exactly and p·Vⁿ is constant.
"""

from __future__ import annotations

from dataclasses import dataclass

from .._jit import fma, inline_ir
from ..constants import GAMMA_AIR, R_AIR, T_ANR
from ..params import spec, validate

__all__ = ["GasParams"]


@dataclass(frozen=True)
class GasParams:
    """Working gas and thermal model of both chambers.

    Notes
    -----
    Paper Eq. 2 (adiabatic, γ = 1.4) is the default; see the module docstring for the
    energy balance that generalises it.
    """

    polytropic_exponent: float = spec(GAMMA_AIR, "-", 1.0, GAMMA_AIR, "n in ṗ = (nR/V)Σq·T − n p V̇/V; 1.4 adiabatic (Eq. 2), 1 isothermal")
    gas_constant: float = spec(R_AIR, "J/(kg·K)", 0.0, 1.0e4, "specific gas constant R", lo_open=True)
    supply_temperature: float = spec(T_ANR, "K", 0.0, 1000.0, "temperature T_s of the supply air", lo_open=True)
    ambient_temperature: float = spec(T_ANR, "K", 0.0, 1000.0, "temperature of air drawn back from the exhaust", lo_open=True)

    def __post_init__(self) -> None:
        validate(self)


@inline_ir
def _chamber_gas(p, m, vol, r_gas):
    """Derived gas state of one chamber: (1/p, 1/V, T, T_ANR/T) in 1/Pa, 1/m³, K, -.

    T = p V / (m R). All four come from one division: the divider (shared by division and
    square root) is what limits the RK4 substep, so the plant avoids every division and
    square root it can (the flows take T_ANR/T, squared temperature factor, and need no
    root of it: :func:`pneuservo.plant.flow._mass_flow`).
    """
    pv = p * vol
    mr = m * r_gas
    g = 1.0 / (pv * mr)
    return vol * mr * g, p * mr * g, pv * pv * g, T_ANR * (mr * mr * g)


@inline_ir
def _chamber_rates(p, inv_vol, dvol, w, e, n, r_gas):
    """(dp/dt, dm/dt) of one chamber (the module docstring's energy balance).

    Parameters are SI: pressure Pa, 1/volume 1/m³, volume rate m³/s, mass inflow
    kg/s, enthalpy inflow / c_p K·kg/s, polytropic exponent, gas constant J/(kg·K).
    """
    dp = n * fma(r_gas, e, -(p * dvol)) * inv_vol
    return dp, w
