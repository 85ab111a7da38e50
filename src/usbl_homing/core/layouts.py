"""Every packed array's layout, by name: the offsets the kernels read and write.

A run's state is a few flat float64 / int64 arrays (``simulation.RunState``), so that numba
passes them cheaply and a slice of a run resumes bit for bit; this module is the one place
that says what lives where. It imports nothing.
"""

# -- the closed-loop state X (RunState.X): plant (13), then the vehicle's law state ------
X_POS, X_QUAT, X_VEL, X_RATE = 0, 3, 7, 10  # p (NED), q (body to NED), v_r, ω (body)
N_PLANT = 13
X_LAW = N_PLANT  # where the vehicle's VehicleState.x starts inside X

# -- VehicleState.x (control_step): d2 (3), ê (3), v̂_c (3) --------------------------------
X_D2, X_E, X_VC = 0, 3, 6
N_X = 9
N_STATE = N_PLANT + N_X

# -- RunState.aux = VehicleState.aux, the belief (float) ---------------------------------
# V2, ρ used, the path length (the simulator's), e used (3), fresh fix, current guarded,
# current used after the guard (3).
A_V2, A_RHO, A_PATH, A_E, A_FRESH, A_GUARDED, A_VC_USED = 0, 1, 2, 3, 6, 7, 8
N_AUX = 11

# -- RunState.counters = VehicleState.counters (int64) -----------------------------------
# plant steps taken, status (the simulator's); the stop rule's count of consecutive fresh
# fixes inside; consecutive fixes refused by the gate; started (law state set at a first fix).
C_STEP, C_STATUS, C_INSIDE, C_REJECTED, C_STARTED = 0, 1, 2, 3, 4
N_COUNTERS = 5

# -- RunState.link: the simulated acoustic link (float) ----------------------------------
# a reply pending, when its ping left, when it arrives, the true range at the ping; a fix
# delivered and not yet used, its time, the fix e (3, body), whether it is an outlier.
L_PENDING, L_T_PING, L_T_ARRIVAL, L_RHO_PING = 0, 1, 2, 3
L_HAVE_FIX, L_T_FIX, L_E_FIX, L_OUTLIER = 4, 5, 6, 9
N_LINK = 10

# -- RunState.metrics (float) -------------------------------------------------------------
M_PATH, M_EFFORT, M_PEAK, M_SAT, M_SAT_ANY = 0, 1, 5, 9, 13
M_PINGS, M_DROPPED, M_RECEIVED, M_USED, M_REJECTED = 14, 15, 16, 17, 18
M_OUTLIERS, M_OUTLIERS_REJECTED, M_GOOD_REJECTED, M_T_REACH = 19, 20, 21, 22
N_METRICS = 23

# -- RunState.act: the actuators (plant_full) ----------------------------------------------
# the applied generalized force τ (6), fin angles (4), fin commands (4), the applied force
# kept for the log (6).
N_FINS = 4
ACT_TAU6, ACT_FIN_ANGLES, ACT_FIN_COMMANDS, ACT_LOGGED = 0, 6, 10, 14
N_ACT = 20

# -- the log's columns (``simulation.COLUMNS``) -------------------------------------------
# plant_full's: the applied generalized force and the fin angles (rudder, stern planes, bow
# planes, differential stern planes)
APPLIED_NAMES = ("tau_applied_u", "tau_applied_v", "tau_applied_w", "tau_applied_p",
                 "tau_applied_q", "tau_applied_r")
FIN_NAMES = ("fin_rudder", "fin_stern", "fin_bow", "fin_roll")
LOG_COLUMNS = APPLIED_NAMES + FIN_NAMES
COLUMNS = (
    "t", "x", "y", "z", "qw", "qx", "qy", "qz", "roll", "pitch", "yaw",
    "u", "v", "w", "ur", "vr", "wr", "p", "q", "r",
    "tau_u", "tau_p", "tau_q", "tau_r", "rho",
    "z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z", "V2",
    "vc_n", "vc_e", "vc_d", "vc_hat_n", "vc_hat_e", "vc_hat_d",
    "etil_n", "etil_e", "etil_d",
    "e_x", "e_y", "e_z", "fix_fresh", "guarded", "true_range",
) + LOG_COLUMNS
N_COLUMNS = len(COLUMNS)
COL = {name: k for k, name in enumerate(COLUMNS)}
# the first column of each group the kernel writes
LOG_T, LOG_POS, LOG_EULER, LOG_VEL_GROUND = COL["t"], COL["x"], COL["roll"], COL["u"]
LOG_VEL_WATER, LOG_RATE, LOG_TAU, LOG_RHO = COL["ur"], COL["p"], COL["tau_u"], COL["rho"]
LOG_Z, LOG_V2, LOG_VC, LOG_VC_HAT = COL["z1"], COL["V2"], COL["vc_n"], COL["vc_hat_n"]
LOG_ETIL, LOG_E, LOG_FRESH, LOG_GUARDED = COL["etil_n"], COL["e_x"], COL["fix_fresh"], COL["guarded"]
LOG_TRUE_RANGE, LOG_APPLIED, LOG_FINS = COL["true_range"], COL[APPLIED_NAMES[0]], COL[FIN_NAMES[0]]
# the vehicle's law state inside X
XV_D2, XV_E, XV_VC = X_LAW + X_D2, X_LAW + X_E, X_LAW + X_VC
