"""What the vehicle computes at a control instant, written once.

``control_step`` (sampled, as on a vehicle): the fix of this instant (brought forward by its
age, through the innovation gate) or the prediction ê; at the first fix, the law's state
(d20 after eq. 7, ê(0) = e(0), v̂_c(0)); the current told to the law; the law (the paper's
(6)-(13) / (20)-(22), or a baseline of baselines.py); saturation; the stop rule's count; the
belief; then d2 and the observer (25) or the dead-reckoning predictor advanced over the
period. ``continuous_rates`` is the continuous-time form (the law and the rates of d2 and of
(25)), evaluated at every RK4 stage by the continuous simulator and by
``HomingController.derivative``. The simulator's kernels (simulation.py, lanes.py), the step
API (controller.py), the Gymnasium policy and replay all call these; this module imports
nothing from the simulator.

The stop rule (``stop_count``): the vehicle believes it has arrived when the ranges of
``stop_confirmations`` consecutive fresh fixes (accepted by the gate) are inside the stop
radius; an instant without a fix leaves the count as it is. The range is the fix's own
(|e| of eq. 24, as measured), not a prediction: what a vehicle can know.

The state is one record, ``VehicleState``: arrays that the simulator's RunState holds too
(so a run's state is still a few arrays), laid out by the offsets below.
"""

from collections import namedtuple

import numpy as np

from ..core.jit import njit, njit_inline, njit_internal
from ..core import geometry as G
from .baselines import LAW_BATISTA, baseline_step
from ..core.layouts import (A_E, A_FRESH, A_GUARDED, A_PATH, A_RHO, A_V2, A_VC_USED,  # noqa: F401
                            C_INSIDE, C_REJECTED, C_STARTED, C_STATUS, C_STEP, N_AUX, N_COUNTERS,
                            N_X, X_D2, X_E, X_VC)
from .homing import _guard_current, initial_free_direction, law_core
from .observer import observer_rate, observer_step_t
from ..sensing.sensors import gate_accepts, predict_step_t, saturate_inplace

# What the law is told of the current.
CURRENT_NONE = 0  # the law assumes none (Section IV)
CURRENT_KNOWN = 1  # the true current (Section V-A)
CURRENT_OBSERVER = 2  # the observer's estimate (Sections V-B, V-C)
CURRENT_MODES = {"none": CURRENT_NONE, "known": CURRENT_KNOWN, "observer": CURRENT_OBSERVER}

# The rate of v̂_c fed to the law with the observer (eq. 27): the estimate treated as a current
# constant in NED (certainty equivalence, v̂̇_c = -S(ω)v̂_c), or the whole rate of (25).
RATE_CERTAINTY_EQUIVALENCE = 0
RATE_OBSERVER = 1
ESTIMATE_RATES = {"certainty-equivalence": RATE_CERTAINTY_EQUIVALENCE,
                  "observer": RATE_OBSERVER}

# The first free direction d20: horizontal to starboard of d(t0), the minimal rotation's, or
# given (``homing.initial_free_direction``).
FREE_LEVEL, FREE_MINIMAL, FREE_GIVEN = 0, 1, 2

# The state's layouts (X_*, A_*, C_*): layouts.py.

VehicleState = namedtuple("VehicleState", [
    "x",  # N_X: d2, ê, v̂_c
    "q_ref",  # 4: the error quaternion's sign reference (Remark 1)
    "tau",  # 4: the command, held until the next instant
    "z",  # 8: the error variables (or a baseline's errors)
    "aux",  # N_AUX: the belief
    "counters",  # N_COUNTERS, int64
    "law_state",  # a baseline law's state (baselines.N_BASELINE_STATE)
])

# The vehicle's configuration: scalars, and the law's records (gains: homing.GainArrays,
# veh_law: the law's vehicle, sensors: the SensorConfig fields the step reads - gate,
# saturation, accelerometer; baseline: baselines.BaselineGains; vc0, d20: 3 each).
StepConfig = namedtuple("StepConfig", [
    "current_mode", "estimate_rate", "law", "k_obs", "gains", "veh_law", "baseline", "sensors",
    "sound_speed", "vc0", "free_mode", "d20", "stop_radius",
])


@njit
def stop_count(count, fresh, rho_fix, stop_radius):
    """The stop rule's count after this instant: consecutive fresh fixes with their range
    ``rho_fix`` inside ``stop_radius``; without a fresh fix the count stands."""
    if not fresh:
        return count
    return count + 1 if rho_fix < stop_radius else 0


@njit_internal
def told_current(current_mode, estimate_rate, R, c_ned, vc_hat, e_til):
    """What the law is told of the current, body axes: (v_c, Rᵀċ, Rᵀc̈, guard) (see
    ``homing.law_core``). ``c_ned``: (c, ċ, c̈) in NED, read in "known" mode; ``vc_hat``: the
    observer's v̂_c; ``e_til``: its innovation e - ê (zero without a fix)."""
    zero = (0.0, 0.0, 0.0)
    if current_mode == CURRENT_KNOWN:  # Section V-A, and its rates when it varies
        return G.mtv(R, c_ned[0]), G.mtv(R, c_ned[1]), G.mtv(R, c_ned[2]), False
    if current_mode == CURRENT_OBSERVER:
        if estimate_rate == RATE_OBSERVER:
            # The whole rate of (25): v̂̇_c = -S(ω)v̂_c - ẽ, i.e. Rᵀċ = -ẽ, with the innovation
            # taken as constant in NED for ω̇_d (Rᵀc̈ = 0: by (26), d/dt(Rẽ) = -R(k_obs ẽ + ṽ_c)
            # and ṽ_c ≈ -k_obs ẽ once ẽ follows ṽ_c; docs/theory-currents.md).
            return vc_hat, G.neg(e_til), zero, True
        # Certainty equivalence (27): v̂_c treated as the constant current it estimates.
        return vc_hat, zero, zero, True
    return zero, zero, zero, False


@njit_internal
def keep_belief(aux, e, fresh, guarded, v_c, gains):
    """What the law believed at this evaluation, for the log: the target position e (body),
    whether it came from a fresh fix, and the current it used (after the estimate guard)."""
    for i in range(3):
        aux[A_E + i] = e[i]
    aux[A_FRESH] = 1.0 if fresh else 0.0
    aux[A_GUARDED] = 1.0 if guarded else 0.0
    used = G.tup(v_c)
    if guarded:  # the law scaled it back (an estimate, or a known current beyond V_d)
        zero = (0.0, 0.0, 0.0)
        used = _guard_current(used, zero, zero, gains.Vd, gains.current_limit)[0]
    for i in range(3):
        aux[A_VC_USED + i] = used[i]


@njit
def first_free_direction(d, v_c, guard, R, free_mode, d20, gains):
    """d20 (after eq. 7) at the first fix, direction ``d``, attitude ``R``, with the current
    the law is told ``v_c`` (guarded as the law guards it): R_e's first column is
    v_r^O / V_d (eqs. 6, 20); see ``homing.initial_free_direction``; a given d20 is taken
    orthogonal to r1 and normalised (as checks.free_direction does at load, where one within
    its minimum angle of ±r1 is refused), so R_e is exact. A tuple."""
    Vd = gains.Vd
    used = G.tup(v_c)
    zero = (0.0, 0.0, 0.0)
    if guard or G.norm(used) >= Vd:
        used = _guard_current(used, zero, zero, Vd, gains.current_limit)[0]
    c_perp = G.axpy(-G.dot(d, used), d, used)  # v_r^O = s d - v_c⊥ (homing.reference_velocity)
    s = np.sqrt(Vd * Vd - G.dot(c_perp, c_perp))
    vro = G.sub(G.scale(s, d), c_perp)
    r1 = np.empty(3)
    for i in range(3):
        r1[i] = vro[i] / Vd
    if free_mode == FREE_GIVEN:
        given = (d20[0], d20[1], d20[2])
        perp = G.axpy(-G.dot(given, G.tup(r1)), G.tup(r1), given)
        return G.scale(1.0 / G.norm(perp), perp)
    return G.tup(initial_free_direction(r1, R, free_mode == FREE_LEVEL))


@njit_inline
def control_step(vs, T, have_fix, e_fix, fix_age, v_r, omega, R, accel, c_ned, cfg):
    """One control instant of a vehicle (sampled mode), in place on ``vs`` (VehicleState).

    Inputs (body frame, SI, tuples): ``have_fix``, the USBL fix ``e_fix`` (eq. 24, about the
    body origin) taken ``fix_age`` s ago; DVL ``v_r``, gyro ``omega``, AHRS attitude ``R``
    (3x3, body to NED), accelerometer ``accel`` (read when cfg.sensors.use_accel);
    ``c_ned`` = (c, ċ, c̈), the current in NED ("known" mode); ``T``: the control period,
    over which the command is held; ``cfg``: StepConfig.

    The new command goes into vs.tau (saturated), its errors into vs.z, the belief into
    vs.aux, the stop rule's count into vs.counters[C_INSIDE]; d2 and ê, v̂_c are advanced
    over T. Before the first fix the law cannot run (it needs d(t0)): the command is zero.
    Returns (V2, ρ, fresh, rejected, saturated flags (4), τ before saturation, v_c told).
    Inlined into the sampled kernel."""
    x, q_ref, tau, z, aux, counters = vs.x, vs.q_ref, vs.tau, vs.z, vs.aux, vs.counters
    s = cfg.sensors
    zero = (0.0, 0.0, 0.0)
    no_flags = (False, False, False, False)
    started = counters[C_STARTED] > 0
    e_hat = (x[X_E], x[X_E + 1], x[X_E + 2])
    vc_hat = (x[X_VC], x[X_VC + 1], x[X_VC + 2])
    v_c = told_current(cfg.current_mode, cfg.estimate_rate, R, c_ned, vc_hat, zero)[0]

    # The fix delivered since the last instant, brought forward to now (age t - t_fix).
    fresh = False
    rejected = False
    e_use = e_hat
    rho_fix = np.inf
    if have_fix:
        e_f = (e_fix[0], e_fix[1], e_fix[2])
        if fix_age > 0.0:  # ė = -v_r - v_c - S(ω)e over the age
            e_f = G.add(e_f, G.scale(fix_age, G.sub(G.sub(G.neg(v_r), v_c),
                                                    G.cross(omega, e_f))))
        accept = True
        if s.gate and started and not gate_accepts(e_f, e_hat, s, cfg.sound_speed):
            counters[C_REJECTED] += 1
            accept = counters[C_REJECTED] > s.gate_max_rejections  # re-acquire after a run
        if accept:
            counters[C_REJECTED] = 0
            fresh = True
            e_use = e_f
            rho_fix = G.norm(e_fix)
        else:
            rejected = True
    if not started:
        if not fresh:  # no command before the first fix
            for i in range(4):
                tau[i] = 0.0
            for i in range(8):
                z[i] = 0.0
            aux[A_V2] = 0.0
            aux[A_RHO] = np.inf
            keep_belief(aux, zero, False, False, zero, cfg.gains)
            return 0.0, np.inf, False, rejected, no_flags, (0.0, 0.0, 0.0, 0.0), v_c
        # The law's state from this first fix: ê(0) = e(0), v̂_c(0), d20.
        counters[C_STARTED] = 1
        vc_hat = (cfg.vc0[0], cfg.vc0[1], cfg.vc0[2])
        rho0 = G.norm(e_use)
        d0 = (e_use[0] / rho0, e_use[1] / rho0, e_use[2] / rho0)
        d20 = first_free_direction(d0, v_c, cfg.current_mode == CURRENT_OBSERVER, R,
                                   cfg.free_mode, cfg.d20, cfg.gains)
        for i in range(3):
            x[X_D2 + i] = d20[i]
            x[X_E + i] = e_use[i]
            x[X_VC + i] = vc_hat[i]
        e_hat = e_use
    rho = G.norm(e_use)
    d = (e_use[0] / rho, e_use[1] / rho, e_use[2] / rho)
    # The observer's innovation this instant (zero without a fresh fix: no measurement).
    e_obs = e_use if fresh else e_hat
    vc_t, c_rate, c_accel, guard = told_current(
        cfg.current_mode, cfg.estimate_rate, R, c_ned, vc_hat,
        (e_obs[0] - e_hat[0], e_obs[1] - e_hat[1], e_obs[2] - e_hat[2]))
    d2 = (x[X_D2], x[X_D2 + 1], x[X_D2 + 2])
    if cfg.law == LAW_BATISTA:
        tau_t, omega_g, q_t, z_t, V2, _, _, guarded = law_core(
            d, rho, v_r, vc_t, c_rate, c_accel, omega, R, d2,
            (q_ref[0], q_ref[1], q_ref[2], q_ref[3]), cfg.gains, cfg.veh_law, accel,
            s.use_accel, guard)
        d2 = G.rotate_tuple(G.scale(T, omega_g), d2)  # exp(S(ω_g) T) d2
        for i in range(3):
            x[X_D2 + i] = d2[i]
    else:  # a baseline on the same e_use; z carries its own errors, q_ref is left as is
        tau_t, z_t = baseline_step(cfg.law, e_use, v_r, omega, R, T, cfg.baseline,
                                   vs.law_state, s)
        q_t = (q_ref[0], q_ref[1], q_ref[2], q_ref[3])
        V2 = 0.0
        guarded = False
    for i in range(4):
        tau[i] = tau_t[i]
        q_ref[i] = q_t[i]
    for i in range(8):
        z[i] = z_t[i]
    keep_belief(aux, e_use, fresh, guarded, vc_t, cfg.gains)
    aux[A_V2] = V2
    aux[A_RHO] = rho
    flags = saturate_inplace(tau, s)
    if fresh and cfg.current_mode == CURRENT_OBSERVER:
        a, b = observer_step_t(e_hat, vc_hat, e_use, v_r, omega, cfg.k_obs, T)
    elif fresh:
        a, b = predict_step_t(e_use, v_c, v_r, omega, T)
    else:
        a, b = predict_step_t(e_hat, v_c, v_r, omega, T)
    for i in range(3):
        x[X_E + i] = a[i]
        x[X_VC + i] = b[i]
    counters[C_INSIDE] = stop_count(counters[C_INSIDE], fresh, rho_fix, cfg.stop_radius)
    return V2, rho, fresh, rejected, flags, tau_t, vc_t


@njit
def control_step_arrays(x, q_ref, tau, z, aux, counters, law_state, T, have_fix, e_fix,
                        fix_age, v_r, omega, R, c_ned, c_rate_ned, c_accel_ned, cfg):
    """``control_step`` on arrays, for Python callers (the step API): the state's arrays are
    changed in place. Returns (V2, ρ, fresh, saturated flags, τ before saturation, v_c)."""
    vs = VehicleState(x=x, q_ref=q_ref, tau=tau, z=z, aux=aux, counters=counters,
                      law_state=law_state)
    V2, rho, fresh, _, flags, tau_t, v_c = control_step(
        vs, T, have_fix, G.tup(e_fix), fix_age, G.tup(v_r), G.tup(omega), R, (0.0, 0.0, 0.0),
        (G.tup(c_ned), G.tup(c_rate_ned), G.tup(c_accel_ned)), cfg)
    tau_law = np.empty(4)
    for i in range(4):
        tau_law[i] = tau_t[i]
    return V2, rho, fresh, flags, tau_law, G.arr(v_c)


@njit_inline
def continuous_rates(e, d, rho, v_r, omega, R, x, q_ref, c_told, gains, veh_law, k_obs,
                     observer_on):
    """The continuous-time form (the paper's idealisation): the law at the fix e = ρ d
    and the rates of the law's state, ḋ2 = S(ω_g) d2 and (25) (zero without the observer);
    ``x``: d2, ê, v̂_c (any indexable); ``c_told``: ``told_current``'s (v_c, Rᵀċ, Rᵀc̈,
    guard). Returns (τ, q, z, V2, guarded, ḋ2, ê̇, v̂̇_c), tuples. Inlined."""
    d2 = (x[X_D2], x[X_D2 + 1], x[X_D2 + 2])
    v_c, c_rate, c_accel, guard = c_told
    tau, omega_g, q, z, V2, _, _, guarded = law_core(
        d, rho, v_r, v_c, c_rate, c_accel, omega, R, d2,
        (q_ref[0], q_ref[1], q_ref[2], q_ref[3]), gains, veh_law, (0.0, 0.0, 0.0), False, guard)
    d2_rate = G.cross(omega_g, d2)
    de = dv = (0.0, 0.0, 0.0)
    if observer_on:
        de, dv = observer_rate((x[X_E], x[X_E + 1], x[X_E + 2]),
                               (x[X_VC], x[X_VC + 1], x[X_VC + 2]), e, v_r, omega, k_obs)
    return tau, q, z, V2, guarded, d2_rate, de, dv


@njit
def continuous_arrays(x, q_ref, counters, have_fix, e_fix, fix_age, v_r, omega, R, c_ned,
                      c_rate_ned, c_accel_ned, cfg):
    """``continuous_rates`` on arrays, for Python callers (``HomingController.derivative``):
    the fix brought forward by its age (or the prediction ê), the law's state set from the
    first fix as ``control_step`` sets it (x and counters changed in place), q_ref read only.
    Returns (τ, z, V2, guarded, v_c told, d/dt of x) as arrays and scalars."""
    zero = (0.0, 0.0, 0.0)
    c3 = (G.tup(c_ned), G.tup(c_rate_ned), G.tup(c_accel_ned))
    v_r_t, omega_t = G.tup(v_r), G.tup(omega)
    v_c = told_current(cfg.current_mode, cfg.estimate_rate, R, c3,
                       (x[X_VC], x[X_VC + 1], x[X_VC + 2]), zero)[0]
    e = (x[X_E], x[X_E + 1], x[X_E + 2])
    if have_fix:
        e = G.tup(e_fix)
        if fix_age > 0.0:
            e = G.add(e, G.scale(fix_age, G.sub(G.sub(G.neg(v_r_t), v_c), G.cross(omega_t, e))))
    rho = G.norm(e)
    d = (e[0] / rho, e[1] / rho, e[2] / rho)
    if counters[C_STARTED] == 0:
        counters[C_STARTED] = 1
        d20 = first_free_direction(d, v_c, cfg.current_mode == CURRENT_OBSERVER, R,
                                   cfg.free_mode, cfg.d20, cfg.gains)
        for i in range(3):
            x[X_D2 + i] = d20[i]
            x[X_E + i] = e[i]
            x[X_VC + i] = cfg.vc0[i]
    e_til = zero
    if have_fix:
        e_til = (e[0] - x[X_E], e[1] - x[X_E + 1], e[2] - x[X_E + 2])
    c_told = told_current(cfg.current_mode, cfg.estimate_rate, R, c3,
                          (x[X_VC], x[X_VC + 1], x[X_VC + 2]), e_til)
    tau, q, z, V2, guarded, d2_rate, de, dv = continuous_rates(
        e, d, rho, v_r_t, omega_t, R, x, q_ref, c_told, cfg.gains, cfg.veh_law, cfg.k_obs,
        cfg.current_mode == CURRENT_OBSERVER)
    tau_a = np.empty(4)
    z_a = np.empty(8)
    dx = np.empty(N_X)
    for i in range(4):
        tau_a[i] = tau[i]
    for i in range(8):
        z_a[i] = z[i]
    for i in range(3):
        dx[X_D2 + i] = d2_rate[i]
        dx[X_E + i] = de[i]
        dx[X_VC + i] = dv[i]
    return tau_a, z_a, V2, guarded, G.arr(c_told[0]), G.arr(e), dx
