"""Index layout of the flat float64 vectors passed to the compiled kernels.

The hot path (dynamics, control laws, RK4 step) is written as pure functions of
NumPy arrays so that numba can compile it and one implementation serves single
runs and batches. Structured settings (frozen dataclasses) are packed into flat
vectors whose layout is defined here and nowhere else. Module-level integers are
compile-time constants for numba.
"""

from .layout import controller, diagnostics, nominal, reference, state

# --- plant vector P -------------------------------------------------------
P_M = 0  # mass (kg)
P_IX = 1  # inertia about body x (kg m^2)
P_IY = 2
P_IZ = 3
P_G = 4  # gravity (m/s^2)
P_L = 5  # arm length in eq. (3) (m)
P_JR = 6  # rotor inertia (kg m^2)
P_B = 7  # thrust coefficient (N / (rad/s)^2)
P_D = 8  # drag-torque coefficient (N m / (rad/s)^2)
P_WMIN = 9  # rotor speed limits (rad/s)
P_WMAX = 10
P_MODEL = 11  # 0: paper eq. (2)/(4); 1: full rigid body (body rates p, q, r)
P_SAT = 12  # 1: rotor-speed saturation on
P_TAU = 13  # motor time constant (s); 0: no motor lag
P_FX = 14  # constant external force in the paper frame (N)
P_FY = 15
P_FZ = 16
P_DRAG = 17  # 1/2 rho C_D A (kg/m): quadratic drag on the air-relative velocity; 0: none
P_WDT = 18  # sample step of the run's wind series (s); 0: still air
P_NSEED = 19  # seed of the measurement noise (an integer < 2^53)
P_NOISE = 20  # 12 standard deviations of the measurement noise, paper-state order
P_GYRO = 32  # 0: the paper's gyroscopic sign (eq. 2); 1: the physical one (eq. 3's spins)
NP = 33

MODEL_PAPER = 0
MODEL_RIGID_BODY = 1

# --- plant state ----------------------------------------------------------
# paper order (eq. 4): phi, phi', theta, theta', psi, psi', z, z', x, x', y, y'
# (with MODEL_RIGID_BODY, slots 1, 3, 5 hold the body rates p, q, r)
NX = state.N
NW = 4  # motor states (rotor speeds, rad/s), used with motor lag
NXP = NX + NW
# event index of a non-finite control channel k: EV_CONTROL + k (above every
# augmented-state index NXP + controller state, which a non-finite state reports)
EV_CONTROL = 100

# --- reference vector R and reference sample r ------------------------------
R_KIND = 0
NR = 24
# sample r: [x, x', x'', x''', x'''', y (5), z (5), psi, psi', psi'']
# then [phi_r, phi_r', phi_r'', theta_r, theta_r', theta_r''] used when the attitude
# reference comes from the reference itself (OuterLoopSettings.attitude_source)
NREF = reference.N
REF_X = reference.x
REF_Y = reference.y
REF_Z = reference.z
REF_PSI = reference.psi
REF_ATT = reference.phi_r

REF_HOVER = 0
REF_STEP = 1
REF_PAPER = 2
REF_CIRCLE = 3
REF_HELIX = 4
REF_LEMNISCATE = 5
REF_ATTITUDE = 6
REF_TABLE = 7  # piecewise polynomial; its table follows the NR header slots
REF_KINDS = 8
# table header slots of a REF_TABLE vector R (its breaks and coefficients start at R[NR])
R_TAB_N = 6  # number of segments n
R_TAB_K = 7  # coefficients per polynomial (degree + 1)

# --- controller vector C ----------------------------------------------------
C_KIND = 0
C_DERIV = 1  # 0: command filter; 1: neglect derivatives of phi_d, theta_d
C_WN = 2  # command filter natural frequency (rad/s)
C_ZETA = 3  # command filter damping
C_MAXTILT = controller.max_tilt  # max commanded tilt (rad)
C_U1MIN = controller.u1_min  # floor on U1 used as divisor in the position loop (N)
C_NXC = 6  # number of controller states
C_NOM = nominal.FIRST  # nominal vehicle model: m, Ix, Iy, Iz, g, l, Jr  (7 values)
C_K = 14  # gains k1..k12 (12 values)
C_ATTSRC = 26  # 0: desired roll/pitch from the position loop; 1: from the reference
C_NEEDS_PLANT = 27  # 1: the controller's state derivatives between samples need the plant state
C_FILTER = 28  # 1: the controller's first four states are the command filter (outer.py)
C_V2 = 29  # 1: the controller writes the BLF's V2 diagnostic (its value at t = 0 is a metric)
C_EXTRA = controller.EXTRA  # controller-specific values
NC = controller.N

# controller kinds (C[C_KIND]) are the registry's (quadblf.control.registry): the
# built-in controllers declare theirs in their own modules

DERIV_FILTER = 0
DERIV_NONE = 1

ATT_FROM_POSITION = 0
ATT_FROM_REFERENCE = 1

# controller states: the command filter always occupies the first four
XC_PHI_F = 0
XC_DPHI_F = 1
XC_THETA_F = 2
XC_DTHETA_F = 3
NXC_FILTER = 4
NXC_MAX = 32

# --- controller diagnostics ---------------------------------------------------
DIAG_NAMES = diagnostics.NAMES
ND = diagnostics.N
D_PHI_C = diagnostics.phi_c
D_THETA_C = diagnostics.theta_c
D_PHI_D = diagnostics.phi_d
D_DPHI_D = diagnostics.phi_d_dot
D_DDPHI_D = diagnostics.phi_d_ddot
D_THETA_D = diagnostics.theta_d
D_DTHETA_D = diagnostics.theta_d_dot
D_DDTHETA_D = diagnostics.theta_d_ddot
D_VATT = diagnostics.V_att
D_VPOS = diagnostics.V_pos
D_GUARD = diagnostics.thrust_guard
D_TILTLIM = diagnostics.tilt_limited
D_V1 = diagnostics.V1
D_V2 = diagnostics.V2
D_MARGIN = diagnostics.margin_phi  # six margins: phi, theta, psi, z, x, y
# c(phi_c) s(theta_c) and s(phi_c) of the held commanded attitude (adaptive: the x/y
# estimate updates between samples); internal, listed by no controller's diagnostic_names
D_CPSTC = diagnostics.cphi_c_stheta_c
D_SPC = diagnostics.sphi_c

# --- controller return codes -------------------------------------------------
CODE_OK = controller.OK
CODE_BARRIER = controller.BARRIER  # an error reached its barrier; axis in the second return value

# --- simulation status codes -------------------------------------------------
ST_COMPLETED = 0
ST_NONFINITE = 1
ST_TILT = 2
ST_BARRIER = 3

# --- record ------------------------------------------------------------------------
# signal-major: rec[REC_*, row]; one row per recorded step
# t | x (12) | ref (24) | u_cmd (4) | u_applied (4) | w (4) | sat mask | diag (ND) | xc (nxc)
REC_T = 0
REC_X = 1
REC_REF = REC_X + NX
REC_UCMD = REC_REF + NREF
REC_UAPP = REC_UCMD + 4
REC_W = REC_UAPP + 4
REC_SAT = REC_W + 4  # bit mask of rotors whose command is outside the speed limits
REC_DIAG = REC_SAT + 1
REC_XC = REC_DIAG + ND

# --- per-run metrics computed during the run (quadblf.results.online) ----------------
# the metric vector's layout is quadblf.results.table's (derived from its metric table)
# running accumulators (scratch of the same run)
A_SUM2 = 0  # 6: sum of squared scaled errors
A_EFFORT = 6  # control effort so far
A_NSAT = 7
A_NGUARD = 8
A_NTILT = 9
A_LAST_ABOVE = 10  # last row index with position error norm >= tol (-1: none)
A_PREV_OUT = 11  # 6: previous row outside (0/1)
A_PREV_T = 17  # time of the previous row
A_PREV_T2 = 18  # time of the row before it
A_PREV_USQ = 19  # ||u||^2 of the previous row
A_RING_N = 20  # rows written into the U1 ring buffer
NA = 24

assert NXP + NXC_MAX <= EV_CONTROL
