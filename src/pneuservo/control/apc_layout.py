"""Array layouts of the paper's controller: state, parameters, Lyapunov truth; mode and fault codes.

``apc_step(state, params, meas, ref, out)`` (:mod:`pneuservo.control.apc_kernel`) reads and
writes float64 arrays laid out by :class:`ApcState` and :class:`ApcParam` (packed by
:func:`pneuservo.control.apc_config.pack_params`); :func:`~pneuservo.control.apc_kernel.apc_lyapunov`
takes the true plant values laid out by :class:`LyapunovTruth`.

The state array is one contiguous block in two parts, split at :data:`N_ADAPTED`: the
controller's state proper, ``state[:N_ADAPTED]`` (adapted estimates, run-time flags, filter
memories: what the next sample's command depends on), and its diagnostics,
``state[N_ADAPTED:]`` (signals of the last sample, saturation, cap and fault flags and their
counts: written by every sample, never read for a later command; the counts only add up, and
:func:`~pneuservo.control.apc_kernel.apc_lyapunov` reads the last sample's signals). A snapshot, a restore or a reset of the
controller touches the first part only; the kernels and every record index see the whole
block, so the split costs no copy.
"""

from enum import IntEnum

__all__ = ["ApcState", "ApcParam", "LyapunovTruth", "N_STATE", "N_PARAM", "N_TRUTH", "MODE_POSITION",
           "MODE_NET_FORCE", "MODE_CHAMBER_FORCE", "MODES", "FAULT_MEAS_NONFINITE", "FAULT_X_RANGE", "FAULT_P_RANGE",
           "FAULT_REF_NONFINITE", "FAULT_INTERNAL", "DFD_MODEL", "DFD_DIFFERENCE", "REG_AT_COMMAND",
           "REG_AT_FEEDFORWARD", "THETA_REG_ACTUAL", "THETA_REG_DESIRED", "LEAK_CONSTANT", "LEAK_PRESSURE",
           "N_ADAPTED", "N_DIAGNOSTIC"]

#: Operating modes (state ``ApcState.MODE``).
MODE_POSITION = 0       #: Ref.X_D, Ref.V_D, Ref.A_D given; compliance via f0
MODE_NET_FORCE = 1      #: Ref.FN_D, Ref.DFN_D given; split with f0
MODE_CHAMBER_FORCE = 2  #: Ref.F1_D, Ref.F2_D, Ref.DF1_D, Ref.DF2_D given
#: every mode code
MODES = (MODE_POSITION, MODE_NET_FORCE, MODE_CHAMBER_FORCE)

#: Fault code bits (state ``ApcState.FAULT_CODE`` of the last faulty sample).
FAULT_MEAS_NONFINITE = 1
FAULT_X_RANGE = 2
FAULT_P_RANGE = 4
FAULT_REF_NONFINITE = 8
FAULT_INTERNAL = 16

#: Ways of obtaining Ḟ_d in position mode (``ApcSettings.dfd_method``).
DFD_MODEL = 0       #: analytic Θ̂·Ẏ − K ṡ with ẍ from the adapted model and measured forces
DFD_DIFFERENCE = 1  #: backward difference of F_d through the Butterworth biquad

#: Where the deadband regressor and region are evaluated (``ApcSettings.regressor_at``,
#: parameter ``ApcParam.DB_REG_AT``); the regressor's own choice is ``deadband.REG_SENSITIVITY``
#: / ``REG_PAPER``.
REG_AT_COMMAND = 0      #: at the command (Eq. 29 literally)
REG_AT_FEEDFORWARD = 1  #: at the feed-forward part of the desired flow
#: Regressor of the Θ update (``ApcSettings.theta_regressor``, parameter ``ApcParam.TH_REG``).
THETA_REG_ACTUAL = 0   #: Y = [ẇ, ẋ, x, 1] (Eq. 27)
THETA_REG_DESIRED = 1  #: Y_d = [ẍ_d, ẋ_d, x_d, 1]
#: The Coulomb regressor's Y5 = tanh(v/v_c) takes the same codes (``ApcSettings.fc_velocity``,
#: parameter ``ApcParam.FC_REG``): THETA_REG_ACTUAL its v = ẋ, THETA_REG_DESIRED v = ẋ_d.
#: Leakage term of the deadband model (``ApcSettings.leakage_model``, parameter ``ApcParam.LEAK_MODEL``).
LEAK_CONSTANT = 0  #: b0 (Eq. 9)
LEAK_PRESSURE = 1  #: b0·ℓ(p), the pressure shape of a centre leak (§2.5)


class ApcState(IntEnum):
    """Controller state vector indices."""

    # adapted estimates (the only quantities the update laws change)
    B0_1 = 0     #: leakage offset b0 of valve 1, V-equivalent
    DN_1 = 1     #: negative deadband boundary d_n of valve 1, V
    DP_1 = 2     #: positive deadband boundary d_p of valve 1, V
    B0_2 = 3     #: b0 of valve 2
    DN_2 = 4     #: d_n of valve 2
    DP_2 = 5     #: d_p of valve 2
    TH_M = 6     #: θ1 = m, kg
    TH_C = 7     #: θ2 = c, N·s/m
    TH_K = 8     #: θ3 = k, N/m
    TH_ETA = 9   #: θ4 = η (external load, without f_atm), N
    TH_FC = 10   #: θ5 = F_c (Coulomb friction, extension of Eq. 7), N
    # run-time flags (0/1 or mode code)
    MODE = 11
    ADAPT_B0 = 12
    ADAPT_DB = 13
    ADAPT_THETA = 14
    # filter memories
    INIT = 15    #: 1 → next valid sample re-initialises the filters
    X_PREV = 16
    VF_Z1 = 17
    VF_Z2 = 18
    FD_PREV = 19
    DF_Z1 = 20
    DF_Z2 = 21
    # diagnostics of the last sample (from N_ADAPTED on)
    V_EST = 22   #: velocity estimate, m/s
    S = 23       #: sliding surface s, m/s
    XT = 24      #: position error x̃, m
    V_D = 25     #: desired velocity used, m/s
    FD = 26      #: desired net force F_d, N
    DFD = 27     #: Ḟ_d, N/s
    F1_D = 28
    F2_D = 29
    DF1_D = 30
    DF2_D = 31
    F1_ERR = 32  #: f̃1 = f1 − f1_d, N
    F2_ERR = 33
    MD1 = 34     #: desired flow valve 1, V-equivalent
    MD2 = 35
    U1_RAW = 36  #: 5 V + model inverse, before saturation, V
    U2_RAW = 37
    REGION1 = 38
    REGION2 = 39
    SAT1 = 40
    SAT2 = 41
    SAT1_COUNT = 42
    SAT2_COUNT = 43
    CAP1 = 44
    CAP2 = 45
    CAP1_COUNT = 46
    CAP2_COUNT = 47
    FAULT = 48
    FAULT_COUNT = 49
    FAULT_CODE = 50
    STEPS = 51
    T_LAST = 52


N_STATE = len(ApcState)
#: states before the diagnostics: ``state[:N_ADAPTED]`` is what the next sample depends on
N_ADAPTED = int(ApcState.V_EST)
#: diagnostics of the last sample, ``state[N_ADAPTED:]``
N_DIAGNOSTIC = N_STATE - N_ADAPTED


class ApcParam(IntEnum):
    """Controller parameter vector indices (packed by :func:`pack_params`)."""

    DT = 0
    A1 = 1
    A2 = 2
    L = 3
    V01 = 4
    V02 = 5
    F_ATM = 6
    GF = 7
    GV = 8
    GFD = 9
    GS = 10
    K = 11
    LAM = 12
    GPSI_B0 = 13
    GPSI_DN = 14
    GPSI_DP = 15
    GG_M = 16
    GG_C = 17
    GG_K = 18
    GG_ETA = 19
    POWER = 20
    REGRESSOR = 21
    D_MIN = 22
    D_MAX = 23
    B0_MAX = 24
    M_MIN = 25
    M_MAX = 26
    C_MAX = 27
    K_MAX = 28
    ETA_MAX = 29
    F0 = 30
    EPS = 31
    F1_MAX = 32
    F2_MAX = 33
    X_MARGIN = 34
    P_MIN = 35
    P_MAX = 36
    VF_B0 = 37
    VF_B1 = 38
    VF_B2 = 39
    VF_A1 = 40
    VF_A2 = 41
    DF_B0 = 42
    DF_B1 = 43
    DF_B2 = 44
    DF_A1 = 45
    DF_A2 = 46
    U_MIN = 47
    U_MAX = 48
    DFD_METHOD = 49
    DB_REG_AT = 50   #: 0: deadband regressor at the command (Eq. 29 literally); 1: at the feed-forward flow
    DB_DEADZONE = 51  #: no d_n, d_p adaptation while |f̃| is below this, N
    TH_REG = 52      #: Θ update regressor: 0 Y = [ẇ, ẋ, x, 1] (Eq. 27); 1 Y_d = [ẍ_d, ẋ_d, x_d, 1]
    TH_DEADZONE = 53  #: continuous dead zone on s in the Θ update, m/s
    TH_LEAK = 54     #: σ-modification leakage rate of m, c, k towards Θ0, 1/s
    TH0_M = 55       #: a-priori Θ0 (the initial values): m, kg
    TH0_C = 56
    TH0_K = 57
    TH0_ETA = 58
    TH_LEAK_ETA = 59  #: σ-modification leakage rate of η towards η0, 1/s
    LEAK_MODEL = 60  #: valve leakage b0: 0 constant (Eq. 9); 1 b0·ℓ(p) with the pressure shape ℓ (docs/controller.md §11)
    LEAK_B = 61      #: critical pressure ratio of the leakage shape ℓ(p), -
    P_SUPPLY = 62    #: supply pressure of the leakage shape, Pa absolute
    LEAK_INV_1MB = 63   #: 1/(1 − b) of the leakage shape, derived, -
    LEAK_PR_LAM = 64    #: start of the (vanishing) laminar band of the leakage shape's φ, derived, -
    LEAK_LAM_SLOPE = 65  #: φ(pr_lam)/(1 − pr_lam) of the leakage shape, derived, -
    GG_FC = 66       #: G_Γ[4,4], Coulomb friction rate, N/m (0: F_c frozen at its initial value)
    FC_VC = 67       #: velocity scale v_c of the Coulomb regressor tanh(v/v_c), m/s
    FC_MAX = 68      #: projection: 0 ≤ F_c ≤ this, N
    FC_REG = 69      #: velocity of the Coulomb regressor: 0 measured ẋ; 1 desired ẋ_d


N_PARAM = len(ApcParam)


class LyapunovTruth(IntEnum):
    """Indices of the ``truth`` vector for :func:`apc_lyapunov` (test and analysis use)."""

    M = 0       #: true mass, kg
    C = 1       #: true θ2
    K = 2       #: true θ3
    ETA = 3     #: true θ4
    B0_1 = 4
    DN_1 = 5
    DP_1 = 6
    B0_2 = 7
    DN_2 = 8
    DP_2 = 9
    V = 10      #: true velocity, m/s (NaN: use the controller's estimate)
    FC = 11     #: true Coulomb friction θ5, N


N_TRUTH = len(LyapunovTruth)
