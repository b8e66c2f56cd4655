"""Physical constants and reference conditions (SI units).

Sources: ISO 8778 / ISO 6358 standard reference atmosphere (ANR) for flow ratings;
specific gas constant and ratio of specific heats of dry air.
"""

#: Specific gas constant of dry air, J/(kg·K).
R_AIR = 287.05
#: Ratio of specific heats of air, c_p/c_v (paper Eq. 2: γ = 1.4).
GAMMA_AIR = 1.4
#: Standard atmospheric pressure, Pa (absolute).
P_ATM = 101_325.0
#: ISO 6358 / ISO 8778 reference (ANR) pressure, Pa.
P_ANR = 100_000.0
#: ISO 6358 / ISO 8778 reference (ANR) temperature, K.
T_ANR = 293.15
#: Density of air at ANR conditions, kg/m³ (ISO 8778: 1.185 kg/m³).
RHO_ANR = 1.185
#: Standard gravity, m/s².
G_STANDARD = 9.80665
#: Valve command with the spool centred, V (the safe state: the overlap closes both chambers,
#: only leakage flows); commands run 0–10 V about it.
SAFE_COMMAND = 5.0
