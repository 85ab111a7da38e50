"""The closed loop: sensors -> USBL estimation -> observer -> homing law -> plant, integrated
with fixed-step RK4.

Two modes:
- ``continuous`` (the paper's idealisation): the law and the observer are evaluated at every
  RK4 stage and their states (d2, ê, v̂_c) are integrated together with the plant;
- ``sampled`` (as on a vehicle): the law runs every control period on the measurements of that
  instant, its command is held (zero-order hold) over the plant steps of the period, d2 is
  turned by exp(S(ω_g) T) and the observer advanced over T with its inputs held.

A run happens inside one compiled kernel per mode (``advance_continuous`` /
``advance_sampled``), called in slices of simulated time: everything the loop carries lives in
a ``RunState`` of arrays, so a slice ends and the next resumes bit for bit (Ctrl-C between
slices, logs grown slice by slice). Python wrappers live in ``runner.py``.
"""

from collections import namedtuple

import numpy as np

from ..core.jit import borrowed, njit, njit_inline, njit_internal, record_of
from ..core import geometry as G
from ..control.baselines import N_BASELINE_STATE
from ..control.step import (A_E, A_FRESH, A_GUARDED, A_PATH, A_RHO, A_V2,  # noqa: F401
                            A_VC_USED, C_INSIDE, C_STATUS, C_STEP, CURRENT_KNOWN,
                            CURRENT_MODES, CURRENT_NONE, CURRENT_OBSERVER, ESTIMATE_RATES,
                            N_AUX, N_COUNTERS, RATE_CERTAINTY_EQUIVALENCE, RATE_OBSERVER,
                            VehicleState, continuous_rates, control_step, keep_belief,
                            stop_count, told_current)
from ..control.homing import law_arrays
from ..core.rk4 import rk4_inplace
from ..core.layouts import (ACT_FIN_ANGLES, ACT_FIN_COMMANDS, ACT_LOGGED, ACT_TAU6,  # noqa: F401
                            COL, COLUMNS, L_E_FIX, L_HAVE_FIX, L_OUTLIER, L_PENDING, L_RHO_PING,
                            L_T_ARRIVAL, L_T_FIX, L_T_PING, LOG_APPLIED, LOG_E, LOG_ETIL,
                            LOG_EULER, LOG_FINS, LOG_FRESH, LOG_GUARDED, LOG_POS, LOG_RATE, LOG_RHO,
                            LOG_T, LOG_TAU, LOG_TRUE_RANGE, LOG_V2, LOG_VC, LOG_VC_HAT,
                            LOG_VEL_GROUND, LOG_VEL_WATER, LOG_Z, N_COLUMNS, N_STATE, X_LAW, X_POS,
                            X_QUAT, X_RATE, X_VEL, XV_D2, XV_E, XV_VC)
from ..core.geometry import euler_zyx_tuple, norm, quat_to_rotmat, quat_to_rotmat_into
from ..sensing.sensors import (M_DROPPED, M_EFFORT, M_GOOD_REJECTED, M_OUTLIERS, M_OUTLIERS_REJECTED,
                               M_PATH, M_PEAK, M_PINGS, M_RECEIVED, M_REJECTED, M_SAT, M_SAT_ANY,
                               M_T_REACH, M_USED, N_LINK, N_METRICS, onboard_measurements_into,
                               true_position_body_t, usbl_fix_into)
from ..model.current import current_pieces  # noqa: F401 (runner and lanes read it here)
from ..model.usbl import fix_from_geometry
from ..model.vehicle import N_PLANT, VEHICLE_FIELDS, plant_rates  # noqa: F401 (re-exported)
from ..model.plant_full import (ACT_FINS, LOG_COLUMNS, N_ACT, N_FINS, N_SCRATCH, PLANT_FULL,
                                applied_for_log, full_rates)

CONTINUOUS = 0
SAMPLED = 1
MODES = {"continuous": CONTINUOUS, "sampled": SAMPLED}

# How the kernel ended a run (what the vehicle can know); the verdict on the truth is
# made from these and the true final range in ``runner.Trajectory``.
RUNNING = -1  # a slice ended before the run did
TIME_OUT = 0  # t_max elapsed
BELIEVED_INSIDE = 1  # the measured or predicted range fell inside the stop radius
NOT_FINITE = 2  # the state became non-finite

# Per-run scalars kept between slices (``RunState.aux``: the vehicle's belief, laid out by
# control_step's A_* offsets, with the path length in A_PATH) and counters
# (``RunState.counters``, int64: control_step's C_* offsets, plant steps and status included).
# Closed-loop state X: plant (13), then the vehicle's law state d2 (3), ê (3), v̂_c (3); the
# log's columns (COLUMNS, COL): layouts.py.
D2 = slice(XV_D2, XV_D2 + 3)
OBS = slice(XV_E, XV_VC + 3)

RunState = namedtuple("RunState", [
    "X",  # closed-loop state (N_STATE)
    "q_ref",  # the error quaternion's sign reference (4)
    "metrics",  # N_METRICS
    "link",  # the acoustic link (N_LINK)
    "tau",  # the command being held (4)
    "z",  # error variables at the last evaluation (8)
    "aux",  # N_AUX scalars: V2, rho, path, e used (3), fresh, guarded, current used (3)
    "counters",  # int64 (N_COUNTERS): step, status, the stop rule's count, gate, started
    "act",  # plant_full.N_ACT: applied τ (6), fin angles, fin commands, logged applied τ (6)
    "law_state",  # a baseline law's state (baselines.N_BASELINE_STATE)
])


LoopConfig = namedtuple("LoopConfig", [
    "target", "current_table", "current_mode", "estimate_rate", "k_obs", "gains", "veh_plant",
    "veh_law", "usbl", "usbl_true", "sensors", "mode", "dt", "control_steps", "n_steps",
    "stop_radius", "log_every", "stop_confirmations", "plant_model", "full", "act",
    "law", "baseline",  # law: baselines.LAWS; baseline: baselines.BaselineGains
    "vc0", "free_mode", "d20",  # v̂_c(0) (3); d20: control_step.FREE_*, the given one (3)
])  # plant_model: plant_full.PLANT_*; full, act: plant_full.FullArrays, ActuatorArrays


@njit
def current_derivatives(t, table):
    """The current in NED at time t and its first two time derivatives (tuples), from the
    piecewise cubic of ``current_pieces``; held constant outside the samples."""
    n = table.shape[0]
    if n == 1 or t < table[0, 0] or t >= table[n - 1, 0]:  # held: no rate
        row = table[0] if (n == 1 or t < table[0, 0]) else table[n - 1]
        return (row[1], row[2], row[3]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    # the segment: the last k with t_k <= t (right-continuous at the samples), by bisection
    # (what np.searchsorted(side="right") - 1 gives, which compiled 0.4 s longer)
    k, hi = 0, n - 1  # t_0 <= t < t_{n-1}
    while hi - k > 1:
        mid = (k + hi) // 2
        if table[mid, 0] <= t:
            k = mid
        else:
            hi = mid
    tau = t - table[k, 0]
    row = table[k]
    c = (row[1] + tau * (row[4] + tau * (row[7] + tau * row[10])),
         row[2] + tau * (row[5] + tau * (row[8] + tau * row[11])),
         row[3] + tau * (row[6] + tau * (row[9] + tau * row[12])))
    c_dot = (row[4] + tau * (2.0 * row[7] + 3.0 * tau * row[10]),
             row[5] + tau * (2.0 * row[8] + 3.0 * tau * row[11]),
             row[6] + tau * (2.0 * row[9] + 3.0 * tau * row[12]))
    c_ddot = (2.0 * row[7] + 6.0 * tau * row[10], 2.0 * row[8] + 6.0 * tau * row[11],
              2.0 * row[9] + 6.0 * tau * row[12])
    return c, c_dot, c_ddot


@njit
def current_at(t, table):
    """``current_derivatives`` as arrays: (v_c, v̇_c, v̈_c) in NED at time t."""
    c, c_dot, c_ddot = current_derivatives(t, table)
    return G.arr(c), G.arr(c_dot), G.arr(c_ddot)


@njit_inline
def sense_into(X, target, usbl, R, times):
    """Noise-free sensors and the USBL fix at closed-loop state X, allocating nothing: the
    attitude into R (3x3), the fix by eqs. (3)-(4), (24) (``usbl.fix_from_geometry``:
    ``times``, scratch for the spherical model's times of arrival). Returns (e, d, rho).
    Inlined, with the fix, into its one call in the continuous loop (``evaluate_fields``)."""
    quat_to_rotmat_into((X[X_QUAT], X[X_QUAT + 1], X[X_QUAT + 2], X[X_QUAT + 3]), R)
    e_true = G.mtv(R, (target[0] - X[X_POS], target[1] - X[X_POS + 1], target[2] - X[X_POS + 2]))
    return fix_from_geometry(e_true, usbl, times)


@njit
def sense(X, target, usbl):
    """``sense_into`` with new arrays: (R, e, d, rho, v_r, omega)."""
    R = np.empty((3, 3))
    e, d, rho = sense_into(X, target, usbl, R, np.empty(usbl.receivers.shape[0]))
    return R, G.arr(e), G.arr(d), rho, X[X_VEL:X_VEL + 3].copy(), X[X_RATE:X_RATE + 3].copy()


@njit
def law_current(t, X, R, omega, e, cfg):
    """What the law is told of the current, by ``cfg.current_mode`` (body axes, tuples):
    (v_c, Rᵀċ, Rᵀc̈, guard) - see ``homing.law_core``. ``e``: the target position the
    observer is fed now (its innovation e - ê enters the rate of (25))."""
    return current_for_law(t, X, R, omega, e, cfg.current_mode, cfg.estimate_rate,
                           cfg.current_table)


@njit_internal
def current_for_law(t, X, R, omega, e, current_mode, estimate_rate, table):
    """``law_current`` on the fields it uses (the hot path passes no LoopConfig: each
    call with it counts references to its ~50 arrays, about 0.5 µs): the NED current of
    this run's table at t, told as ``control_step.told_current`` tells it."""
    zero = (0.0, 0.0, 0.0)
    c_ned = (zero, zero, zero)
    if current_mode == CURRENT_KNOWN:
        c_ned = current_derivatives(t, table)
    return told_current(current_mode, estimate_rate, R, c_ned, (X[XV_VC], X[XV_VC + 1],
                        X[XV_VC + 2]), (e[0] - X[XV_E], e[1] - X[XV_E + 1], e[2] - X[XV_E + 2]))


# Scratch of the continuous loop (``ContinuousWork``): R (3x3), the receivers' times of
# arrival, and for the full plant its τ (6), fin angles (4, zero), current (3) and scratch.
F_TAU6, F_FINS, F_VC, F_SCRATCH = 0, 6, 10, 13
N_FULL_WORK = F_SCRATCH + N_SCRATCH
ContinuousWork = namedtuple("ContinuousWork", ["k1", "k", "acc", "xt", "R", "times", "full",
                                               "p_old"])


@njit_internal
def continuous_work(n_receivers):
    """The scratch arrays of one continuous run (allocated once per kernel call)."""
    return ContinuousWork(k1=np.empty(N_STATE), k=np.empty(N_STATE), acc=np.empty(N_STATE),
                          xt=np.empty(N_STATE), R=np.empty((3, 3)),
                          times=np.empty(n_receivers), full=np.zeros(N_FULL_WORK),
                          p_old=np.empty(3))


def full_or_none(cfg):
    """The full plant's arrays for the continuous kernels, or None for the reduced plant: a
    type, so that a run compiles only the plant it uses (numba prunes ``full is None``)."""
    return cfg.full if cfg.plant_model == PLANT_FULL else None


@njit
def evaluate_into(t, X, q_ref, cfg, out, R, times, fw):
    """Sensors, observer and law at X, and Ẋ of the continuous closed loop there into
    ``out`` (N_STATE): plant, ḋ2 = S(ω_g) d2 and the observer (25); R, times, fw: scratch
    (``ContinuousWork``). Returns tuples (tau, q, z, V2, rho, e, guarded, v_c) (the last
    three: the belief, for the log; v_c before the guard)."""
    if cfg.plant_model == PLANT_FULL:
        return evaluate_fields(t, X, q_ref, cfg.target, cfg.usbl, cfg.current_table,
                               cfg.current_mode, cfg.estimate_rate, cfg.k_obs, cfg.gains,
                               cfg.veh_law, cfg.veh_plant.flat, cfg.full, out, R, times, fw)
    return evaluate_fields(t, X, q_ref, cfg.target, cfg.usbl, cfg.current_table,
                           cfg.current_mode, cfg.estimate_rate, cfg.k_obs, cfg.gains,
                           cfg.veh_law, cfg.veh_plant.flat, None, out, R, times, fw)


@njit_internal
def evaluate_fields(t, X, q_ref, target, usbl, table, current_mode, estimate_rate, k_obs, gains,
                    veh_law, plant_params, full, out, R, times, fw):
    """``evaluate_into`` on the LoopConfig fields it uses (a LoopConfig passed in the hot loop
    costs the reference counts of its ~50 arrays); ``full``: the full plant's arrays, or None
    for the reduced plant (``full_or_none``); ``plant_params``: the plant's
    VehicleArrays.flat (a record passed to a call is passed field by field). One compiled
    function for the kernel's four evaluations a step (inlined at its two call sites, it
    doubled the kernel's compile time);
    the kernel passes it ``borrowed`` arrays, so the call counts no references. Not inlined:
    numba decides ``full is None`` when compiling only on a function's own argument."""
    e, d, rho = sense_into(X, target, usbl, R, times)
    v_r = (X[X_VEL], X[X_VEL + 1], X[X_VEL + 2])
    omega = (X[X_RATE], X[X_RATE + 1], X[X_RATE + 2])
    v_c, c_rate, c_accel, guard = current_for_law(t, X, R, omega, e, current_mode,
                                                  estimate_rate, table)
    tau, q, z, V2, guarded, d2_rate, de, dv = continuous_rates(
        e, d, rho, v_r, omega, R, X[X_LAW:N_STATE], q_ref, (v_c, c_rate, c_accel, guard), gains,
        veh_law, k_obs, current_mode == CURRENT_OBSERVER)
    vc = current_derivatives(t, table)[0]
    if full is None:
        plant_rates(X, tau, plant_params, vc, out)  # fills out[0:13]
    else:  # ideal actuators (fins need the sampled loop)
        fw[F_TAU6] = tau[0]
        fw[F_TAU6 + 1] = 0.0
        fw[F_TAU6 + 2] = 0.0
        for i in range(3):
            fw[F_TAU6 + 3 + i] = tau[1 + i]
            fw[F_VC + i] = vc[i]
        full_rates(X, fw[F_TAU6:F_FINS], fw[F_FINS:F_VC], False, full, fw[F_VC:F_SCRATCH],
                   out, fw[F_SCRATCH:])
    for i in range(3):
        out[XV_D2 + i] = d2_rate[i]
        out[XV_E + i] = de[i]
        out[XV_VC + i] = dv[i]
    return tau, q, z, V2, rho, e, guarded, v_c


@njit
def evaluate(t, X, q_ref, cfg):
    """``evaluate_into`` with new arrays: (Ẋ, tau, q, z, V2, rho, e, guarded, v_c)."""
    w = continuous_work(cfg.usbl.receivers.shape[0])
    tau, q, z, V2, rho, e, guarded, v_c = evaluate_into(t, X, q_ref, cfg, w.k1, w.R, w.times,
                                                        w.full)
    tau_a, q_a, z_a = law_arrays(tau, q, z)
    return w.k1, tau_a, q_a, z_a, V2, rho, G.arr(e), guarded, G.arr(v_c)


@njit
def closed_loop_derivative(t, X, q_ref, cfg):
    """Ẋ of the continuous closed loop (see ``evaluate_into``), as a new array."""
    w = continuous_work(cfg.usbl.receivers.shape[0])
    evaluate_into(t, X, q_ref, cfg, w.k1, w.R, w.times, w.full)
    return w.k1


@njit
def rk4_closed_loop_inplace(t, X, q_ref, dt, cfg, w):
    """One RK4 step of the whole continuous loop (see ``rk4_step_fields``)."""
    if cfg.plant_model == PLANT_FULL:
        rk4_step_fields(t, X, q_ref, dt, cfg.target, cfg.usbl, cfg.current_table,
                        cfg.current_mode, cfg.estimate_rate, cfg.k_obs, cfg.gains, cfg.veh_law,
                        cfg.veh_plant.flat, cfg.full, w)
    else:
        rk4_step_fields(t, X, q_ref, dt, cfg.target, cfg.usbl, cfg.current_table,
                        cfg.current_mode, cfg.estimate_rate, cfg.k_obs, cfg.gains, cfg.veh_law,
                        cfg.veh_plant.flat, None, w)


@njit_internal
def _closed_loop_rate(t, x, out, args):
    """Ẋ of the continuous closed loop for the RK4 scaffold (``rk4.rk4_inplace``): the
    LoopConfig fields of ``evaluate_fields`` and its scratch, as ``args``."""
    (q_ref, target, usbl, table, current_mode, estimate_rate, k_obs, gains, veh_law,
     plant_params, full, R, times, fw) = args
    evaluate_fields(t, x, q_ref, target, usbl, table, current_mode, estimate_rate, k_obs,
                    gains, veh_law, plant_params, full, out, R, times, fw)


@njit_inline
def rk4_step_fields(t, X, q_ref, dt, target, usbl, table, current_mode, estimate_rate, k_obs,
                    gains, veh_law, plant_params, full, w):
    """One RK4 step of the whole continuous loop, in place, with ``w.k1`` = Ẋ at (t, X)
    already evaluated (``evaluate_fields``); ``w``: the run's ContinuousWork, so nothing is
    allocated."""
    rk4_inplace(_closed_loop_rate, t, X, N_STATE, dt, True, w.k1, w.k, w.acc, w.xt,
                (q_ref, target, usbl, table, current_mode, estimate_rate, k_obs, gains,
                 veh_law, plant_params, full, w.R, w.times, w.full))


@njit
def rk4_closed_loop(t, X, q_ref, dt, cfg):
    """``rk4_closed_loop_inplace`` on a copy: the new state."""
    w = continuous_work(cfg.usbl.receivers.shape[0])
    evaluate_into(t, X, q_ref, cfg, w.k1, w.R, w.times, w.full)
    Xn = X.copy()
    rk4_closed_loop_inplace(t, Xn, q_ref, dt, cfg, w)
    return Xn


@njit_internal
def _plant_rate(t, x, out, args):
    """ẋ of the reduced plant (eqs. 1-2, 17) for ``rk4.rk4_inplace``: args = (τ, P, v_c)."""
    tau, P, current_ned = args
    plant_rates(x, tau, P, current_ned, out)


@njit
def rk4_plant_inplace(x, tau, dt, veh, current_ned, work):
    """One RK4 step of one vehicle's plant, in place, with the input held (zero-order hold);
    ``work`` is a (5, 13) scratch array, so the loop allocates nothing. The current enters
    only ṗ, additively, so one value, RK4's weighted mean of it over the step, gives exactly
    the RK4 result (callers pass ``current_step_mean``). The step API, the Gymnasium
    environment and the tests use it; runs step blocks of vehicles (lanes.rk4_lanes, the
    same arithmetic)."""
    rk4_inplace(_plant_rate, 0.0, x, N_PLANT, dt, False, work[2], work[1], work[0], work[4],
                (tau, veh.flat, current_ned))


@njit
def rk4_plant(x, tau, dt, veh, current_ned):
    """``rk4_plant_inplace`` on a copy: the new state."""
    xn = x.copy()
    rk4_plant_inplace(xn, tau, dt, veh, current_ned, np.empty((5, N_PLANT)))
    return xn


@njit
def write_row(log, row, t, st, target, current_table, current_mode):
    """One row of COLUMNS from the run state ``st`` (scalar copies: cheap to compile, no
    temporaries)."""
    X, tau, z, aux = st.X, st.tau, st.z, st.aux
    R = quat_to_rotmat(X[X_QUAT:X_QUAT + 4])
    vc = current_derivatives(t, current_table)[0]
    vcb = G.mtv(R, vc)
    eul = euler_zyx_tuple(R)
    out = log[row]
    out[LOG_T] = t
    for i in range(7):
        out[LOG_POS + i] = X[X_POS + i]  # x, y, z, qw, qx, qy, qz
    for i in range(3):
        out[LOG_EULER + i] = eul[i]
        out[LOG_VEL_GROUND + i] = X[X_VEL + i] + vcb[i]  # over ground
        out[LOG_VEL_WATER + i] = X[X_VEL + i]  # relative to the water
        out[LOG_RATE + i] = X[X_RATE + i]
        out[LOG_VC + i] = vc[i]
    for i in range(4):
        out[LOG_TAU + i] = tau[i]
    out[LOG_RHO] = aux[A_RHO]
    for i in range(8):
        out[LOG_Z + i] = z[i]
    out[LOG_V2] = aux[A_V2]
    for i in range(6):
        out[LOG_VC_HAT + i] = 0.0  # and LOG_ETIL
    if current_mode != CURRENT_NONE:  # the current the law used, after the guard, in NED
        vch = G.mv(R, (aux[A_VC_USED], aux[A_VC_USED + 1], aux[A_VC_USED + 2]))
        for i in range(3):
            out[LOG_VC_HAT + i] = vch[i]
    dx, dy, dz = target[0] - X[X_POS], target[1] - X[X_POS + 1], target[2] - X[X_POS + 2]
    if current_mode == CURRENT_OBSERVER:
        e_true = G.mtv(R, (dx, dy, dz))
        etil = G.mv(R, (e_true[0] - X[XV_E], e_true[1] - X[XV_E + 1], e_true[2] - X[XV_E + 2]))
        for i in range(3):
            out[LOG_ETIL + i] = etil[i]
    for i in range(3):
        out[LOG_E + i] = aux[A_E + i]
    out[LOG_FRESH] = aux[A_FRESH]
    out[LOG_GUARDED] = aux[A_GUARDED]
    out[LOG_TRUE_RANGE] = np.sqrt(dx * dx + dy * dy + dz * dz)
    for i in range(6):  # plant_full's applied force, kept by log_actuators
        out[LOG_APPLIED + i] = st.act[ACT_LOGGED + i]
    for i in range(N_FINS):
        out[LOG_FINS + i] = st.act[ACT_FIN_ANGLES + i]


@njit_internal
def log_actuators(st, plant_model, act_model, full):
    """The applied generalized force for the log (RunState.act's ACT_LOGGED): the actuators' at the
    current state on the full plant, the command itself with ideal actuators on the reduced."""
    act = st.act
    if plant_model == PLANT_FULL:
        applied_for_log(st.X, act[ACT_TAU6:ACT_TAU6 + 6], act[ACT_FIN_ANGLES:ACT_FIN_COMMANDS],
                        act_model == ACT_FINS, full, act[ACT_LOGGED:ACT_LOGGED + 6])
    else:
        log_command(act, st.tau)


@njit_internal
def log_command(act, tau):
    """``log_actuators`` of the reduced plant: the command itself (ideal actuators)."""
    for i in range(6):
        act[ACT_LOGGED + i] = 0.0
    act[ACT_LOGGED] = tau[0]  # X
    for i in range(3):
        act[ACT_LOGGED + 3 + i] = tau[1 + i]  # K, M, N


@njit_internal
def all_finite(X):
    for i in range(X.shape[0]):
        if not np.isfinite(X[i]):
            return False
    return True


@njit_inline
def control_instant(t, X, vs, link, metrics, table, veh, rng, R_m, s, T, step_cfg):
    """Sampled mode, one control instant of a simulated vehicle: its sensors
    (``sensors.onboard_measurements_into``: the accelerometer reads the command still held
    in ``vs.tau``, the attitude goes into ``R_m``, 3x3 scratch), the fix the link delivered
    since the last instant, the current of this run's ``table`` at t, then the vehicle's own
    ``control_step.control_step`` on its state ``vs`` (VehicleState: views of the RunState)
    with ``step_cfg`` (StepConfig); the link and metrics count what happened. ``veh``: the
    run's plant vehicle (accelerometer); ``s``: the SensorConfig; ``T``: the control
    period. Returns (V2, rho). Inlined into the kernel (``lanes.advance_lanes``)."""
    v_r, omega, accel = onboard_measurements_into(X, vs.tau, s, veh, rng, R_m)
    have_fix = link[L_HAVE_FIX] > 0.5
    if have_fix:
        link[L_HAVE_FIX] = 0.0
        metrics[M_RECEIVED] += 1
    zero = (0.0, 0.0, 0.0)
    c_ned = (zero, zero, zero)
    if step_cfg.current_mode == CURRENT_KNOWN:
        c_ned = current_derivatives(t, table)
    V2, rho, fresh, rejected, flags, _, _ = control_step(
        vs, T, have_fix, (link[L_E_FIX], link[L_E_FIX + 1], link[L_E_FIX + 2]), t - link[L_T_FIX], v_r, omega, R_m, accel,
        c_ned, step_cfg)
    if fresh:
        metrics[M_USED] += 1
    elif rejected:
        metrics[M_REJECTED] += 1
        if link[L_OUTLIER] > 0.5:
            metrics[M_OUTLIERS_REJECTED] += 1
        else:
            metrics[M_GOOD_REJECTED] += 1
    for i in range(4):
        if flags[i]:
            metrics[M_SAT + i] += T
    if flags[0] or flags[1] or flags[2] or flags[3]:
        metrics[M_SAT_ANY] += T
    return V2, rho


@njit_inline
def ping(t, X, link, metrics, target, s, usbl, ut, rng, times):
    """Interrogate the transponder: a dropout, or a fix now (no latency) or a reply expected
    after the two-way travel time. (``s``: sensors; ``usbl``/``ut``: assumed and true array;
    ``times``: scratch for the receivers' times of arrival.)"""
    if link[L_PENDING] > 0.5:  # still waiting for the last reply: the transceiver does not re-ping
        return
    metrics[M_PINGS] += 1
    e = true_position_body_t(X, target)
    m = ut.mount
    rho_true = norm((e[0] - m[0], e[1] - m[1], e[2] - m[2]))
    p = s.p_drop + s.p_drop_per_m * rho_true
    if p > 0.0 and rng.random() < p:
        metrics[M_DROPPED] += 1
        return
    if s.latency:
        link[L_PENDING] = 1.0
        link[L_T_PING] = t
        link[L_T_ARRIVAL] = t + 2.0 * rho_true / ut.sound_speed
        link[L_RHO_PING] = rho_true
    else:
        deliver(t, X, -1.0, link, metrics, target, s, usbl, ut, rng, times)


@njit_inline
def deliver(t, X, rho_ping, link, metrics, target, s, usbl, ut, rng, times):
    """A reply has arrived: make the fix and keep it for the next control instant."""
    e_fix, outlier = usbl_fix_into(X, rho_ping, target, s, usbl, ut, rng, times)
    link[L_PENDING] = 0.0
    link[L_HAVE_FIX] = 1.0
    link[L_T_FIX] = t
    for i in range(3):
        link[L_E_FIX + i] = e_fix[i]
    link[L_OUTLIER] = 1.0 if outlier else 0.0
    if outlier:
        metrics[M_OUTLIERS] += 1


@njit_internal
def current_into(t, table, out):
    """``current_derivatives``' value without allocating (for the plant step)."""
    c = current_derivatives(t, table)[0]
    out[0], out[1], out[2] = c[0], c[1], c[2]


@njit
def current_step_mean(t, dt, table, out):
    """The current's mean over a plant step as RK4 weighs it, (c(t) + 4 c(t + dt/2) +
    c(t + dt)) / 6 (Simpson): the current enters only ṗ, additively, so this one value gives
    RK4's exact result, and for a cubic within the step the exact integral."""
    a = current_derivatives(t, table)[0]
    b = current_derivatives(t + 0.5 * dt, table)[0]
    c = current_derivatives(t + dt, table)[0]
    for i in range(3):
        out[i] = (a[i] + 4.0 * b[i] + c[i]) / 6.0


@njit_internal
def termination(step, t, X, V2, stop_confirmations, n_steps, counters, metrics):
    """After the law has run at ``step``: (done, status). The stop rule is the vehicle's
    (``control_step.stop_count``, counted in ``counters[C_INSIDE]``): ``stop_confirmations``
    consecutive fresh fixes inside the stop radius; the verdict on the truth comes later."""
    if not all_finite(X) or not np.isfinite(V2):
        return True, NOT_FINITE
    if counters[C_INSIDE] >= stop_confirmations:
        metrics[M_T_REACH] = t
        return True, BELIEVED_INSIDE
    return step >= n_steps, TIME_OUT


@njit_internal
def account(X, p_old, tau, dt, metrics):
    """Path length, control effort and peak inputs over one plant step."""
    dx = X[X_POS] - p_old[0]
    dy = X[X_POS + 1] - p_old[1]
    dz = X[X_POS + 2] - p_old[2]
    metrics[M_PATH] += np.sqrt(dx * dx + dy * dy + dz * dz)
    for i in range(4):
        metrics[M_EFFORT + i] += tau[i] * tau[i] * dt
        if abs(tau[i]) > metrics[M_PEAK + i]:
            metrics[M_PEAK + i] = abs(tau[i])


def new_run_state(X0, q_ref0):
    """A RunState at t0: copies of the initial state and sign reference, zeroed metrics."""
    metrics = np.zeros(N_METRICS)
    metrics[M_T_REACH] = -1.0  # not reached
    aux = np.zeros(N_AUX)
    aux[A_RHO] = np.inf
    counters = np.zeros(N_COUNTERS, dtype=np.int64)
    counters[C_STATUS] = RUNNING
    return RunState(X=np.array(X0, dtype=float), q_ref=np.array(q_ref0, dtype=float),
                    metrics=metrics, link=np.zeros(N_LINK), tau=np.zeros(4), z=np.zeros(8),
                    aux=aux, counters=counters, act=np.zeros(N_ACT),
                    law_state=np.zeros(N_BASELINE_STATE))


def records_of(parts_list, names=None):
    """``record_of`` each of ``parts_list`` (namedtuples of one kind), as one record array:
    item i is parts_list[i]'s record, read in compiled code as one pointer that no reference
    count follows (a lane's plant vehicle in ``lanes.advance_lanes``)."""
    return np.concatenate([record_of(p, names) for p in parts_list]).view(np.recarray)


# The records the sampled kernel (``lanes.advance_lanes``) reads for the LoopConfig's fields
# of these names.
KernelRecords = namedtuple("KernelRecords", ["usbl", "usbl_true", "sensors", "gains",
                                             "veh_law"])




def kernel_records(cfg):
    """The KernelRecords of a LoopConfig (``record_of`` each field)."""
    return KernelRecords(usbl=record_of(cfg.usbl), usbl_true=record_of(cfg.usbl_true),
                         sensors=record_of(cfg.sensors), gains=record_of(cfg.gains),
                         veh_law=record_of(cfg.veh_law, VEHICLE_FIELDS))


# The LoopConfig fields the continuous kernel uses (plant_params: veh_plant.flat; usbl, gains
# and veh_law as records, ``record_of``): its compiled entry unboxes a dozen arrays instead of
# the LoopConfig's ~50 (compile time, and Python's dispatch of each slice).
ContinuousConfig = namedtuple("ContinuousConfig", [
    "target", "usbl", "current_table", "current_mode", "estimate_rate", "k_obs", "gains",
    "veh_law", "plant_params", "act_model", "dt", "log_every", "n_steps", "stop_radius",
    "stop_confirmations"])


def continuous_config(cfg):
    """The ContinuousConfig of a LoopConfig (the records hold copies of its fields; the other
    arrays are the LoopConfig's own)."""
    return ContinuousConfig(
        target=cfg.target, usbl=record_of(cfg.usbl), current_table=cfg.current_table,
        current_mode=cfg.current_mode, estimate_rate=cfg.estimate_rate, k_obs=cfg.k_obs,
        gains=record_of(cfg.gains), veh_law=record_of(cfg.veh_law, VEHICLE_FIELDS),
        plant_params=cfg.veh_plant.flat, act_model=cfg.act.model, dt=cfg.dt,
        log_every=cfg.log_every, n_steps=cfg.n_steps, stop_radius=cfg.stop_radius,
        stop_confirmations=cfg.stop_confirmations)


def advance_continuous(st, cfg, log, step_end):
    """The paper's idealisation, law and observer inside every RK4 stage, from the state's
    step up to ``step_end`` (or the run's end). Writes log rows from row 0 of ``log``;
    returns the rows written. The run has ended when ``counters[C_STATUS] != RUNNING``.
    The compiled kernel is specialised on the plant (``full_or_none``)."""
    return continuous_kernel(st, continuous_config(cfg), log, step_end, full_or_none(cfg))


@njit_internal
def keep_alive(x):
    """A use of ``x``: numba frees an array after its last use, so a kernel that hands out
    ``borrowed`` views of an array it allocated calls this after the views' last use."""
    return None


@njit
def continuous_kernel(st, cc, log, step_end, full):
    """``advance_continuous`` (``cc``: its ContinuousConfig; ``full``: see
    ``evaluate_fields``; ``full is None`` is decided when compiling, so only the argument
    itself is tested). The loop runs on views of every array that count no references
    (``_jit.borrowed``): st, cc, log and full belong to the caller, and the scratch ``work``
    is kept alive until the loop ends."""
    work = continuous_work(cc.usbl[0].receivers.shape[0])
    w, cfg, full_arrays = borrowed(work), borrowed(cc), borrowed(full)
    X, q_ref, metrics, aux, counters = borrowed((st.X, st.q_ref, st.metrics, st.aux,
                                                 st.counters))
    tau_held, z_held, act, log = borrowed((st.tau, st.z, st.act, log))
    st = borrowed(st)
    row = np.int64(0)  # not Literal[int](0): numba would compile write_row for both
    step = counters[C_STEP]
    p_old = w.p_old
    log_every, dt = cfg.log_every, cfg.dt
    stop_radius, stop_confirmations, n_steps = cfg.stop_radius, cfg.stop_confirmations, cfg.n_steps
    # the fields the loop uses, unpacked once (see ``evaluate_fields``); the records' items
    target, table, current_mode = cfg.target, cfg.current_table, cfg.current_mode
    estimate_rate, k_obs = cfg.estimate_rate, cfg.k_obs
    usbl, gains, veh_law = cfg.usbl[0], cfg.gains[0], cfg.veh_law[0]
    plant_params, act_model = cfg.plant_params, cfg.act_model
    # the next log step (step % log_every == 0) as a count: no 64-bit division per step
    next_log = (step + log_every - 1) // log_every * log_every
    while True:
        t = step * dt
        tau, q, z, V2, rho, e, guarded, v_c = evaluate_fields(
            t, X, q_ref, target, usbl, table, current_mode, estimate_rate, k_obs, gains,
            veh_law, plant_params, full_arrays, w.k1, w.R, w.times, w.full)
        for i in range(4):
            q_ref[i] = q[i]
            tau_held[i] = tau[i]
        for i in range(8):
            z_held[i] = z[i]
        aux[A_V2] = V2
        aux[A_RHO] = rho
        keep_belief(aux, e, True, guarded, v_c, gains)
        counters[C_INSIDE] = stop_count(counters[C_INSIDE], True, rho, stop_radius)
        done, status = termination(step, t, X, V2, stop_confirmations, n_steps, counters,
                                   metrics)
        log_now = step == next_log
        if log_now:
            next_log += log_every
        if (log_now or done) and row < log.shape[0]:
            if full is None:
                log_command(act, tau_held)
            else:
                act[ACT_TAU6] = tau[0]
                for i in range(3):
                    act[ACT_TAU6 + 3 + i] = tau[1 + i]
                log_actuators(st, PLANT_FULL, act_model, full_arrays)
            write_row(log, row, t, st, target, table, current_mode)
            row += 1
        if done:
            counters[C_STATUS] = status
            break
        p_old[0], p_old[1], p_old[2] = X[X_POS], X[X_POS + 1], X[X_POS + 2]
        rk4_step_fields(t, X, q_ref, dt, target, usbl, table, current_mode, estimate_rate,
                        k_obs, gains, veh_law, plant_params, full_arrays, w)
        account(X, p_old, tau_held, dt, metrics)
        step += 1
        if step >= step_end:  # the slice ends; the next one starts at this step
            break
    counters[C_STEP] = step
    keep_alive(work)
    return row
