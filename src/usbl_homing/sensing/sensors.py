"""Onboard sensors and the acoustic link in sampled mode: seeded noise (paper simulation 3),
USBL pings with acoustic latency, dropouts, outliers, an innovation gate, sound-speed and
mounting errors, and the accelerometer of Remark 3. All randomness comes from the run's one
``numpy.random.Generator``.

The array the physics uses (``cfg.usbl_true``: misaligned receivers, true sound speed) may
differ from the one the estimator assumes (``cfg.usbl``).
"""

from collections import namedtuple

import numpy as np

from ..core import geometry as G
from ..core.jit import njit, quotient
from ..core.geometry import (euler_zyx_tuple, matTvec, norm, quat_to_rotmat, quat_to_rotmat_into,
                             rotmat_entries, rotmat_from_euler_zyx_into)
from ..core.layouts import (M_DROPPED, M_EFFORT, M_GOOD_REJECTED, M_OUTLIERS,  # noqa: F401
                            M_OUTLIERS_REJECTED, M_PATH, M_PEAK, M_PINGS, M_RECEIVED, M_REJECTED,
                            M_SAT, M_SAT_ANY, M_T_REACH, M_USED, N_LINK, N_METRICS, X_POS,
                            X_QUAT, X_RATE, X_VEL)
from ..core.rk4 import rk4_pair
from ..model.usbl import (estimate_position, measure, position_from_direction_t, times_into,
                          times_product)
from ..model.vehicle import linear_acceleration

SensorConfig = namedtuple("SensorConfig", [
    "noisy",  # any USBL timing noise at all (then times of arrival are drawn per receiver)
    "dvl_sigma", "roll_pitch_sigma", "yaw_sigma", "gyro_sigma",  # m/s, rad, rad, rad/s
    "use_accel", "accel_sigma",  # Remark 3; m/s²
    "range_time_sigma", "toa_sigma",  # s: common mode (range), differential (each receiver)
    "ping_steps", "latency",  # plant steps between pings; reply after a two-way travel time
    "p_drop", "p_drop_per_m", "p_outlier", "outlier_m",
    "gate", "gate_sigmas", "gate_floor_m", "gate_max_rejections", "dir_cov",
    "saturate", "max_tau",
])

# The metrics and link layouts (M_*, N_METRICS, N_LINK): layouts.py.


def no_sensor_noise(max_tau=None):
    """An ideal SensorConfig: the paper's noise-free measurements, a fix every control period."""
    return SensorConfig(
        noisy=False, dvl_sigma=0.0, roll_pitch_sigma=0.0, yaw_sigma=0.0, gyro_sigma=0.0,
        use_accel=False, accel_sigma=0.0, range_time_sigma=0.0, toa_sigma=0.0, ping_steps=0,
        latency=False, p_drop=0.0, p_drop_per_m=0.0, p_outlier=0.0, outlier_m=0.0,
        gate=False, gate_sigmas=4.0, gate_floor_m=1.0, gate_max_rejections=5,
        dir_cov=np.zeros((3, 3)),
        saturate=False, max_tau=np.full(4, np.inf) if max_tau is None else max_tau)


def direction_covariance(array, toa_sigma):
    """Covariance (3x3) of G Δ, the unnormalised direction of eq. (4), when each receiver's
    time of arrival has independent noise ``toa_sigma`` (s): σ² G B Bᵀ Gᵀ, with B the
    pair-receiver incidence matrix (each TDOA is t_i - t_j)."""
    GB = array.times_map  # G B without forming B (N(N-1)/2 x N)
    return toa_sigma ** 2 * (GB @ GB.T)


@njit
def normal3(rng, sigma):
    out = np.empty(3)
    for i in range(3):
        out[i] = sigma * rng.standard_normal()
    return out


@njit
def _noisy3(X, i0, rng, sigma):
    """X[i0:i0+3] plus independent N(0, sigma²) noise (drawn in order), as a tuple."""
    if sigma > 0:
        n0 = sigma * rng.standard_normal()
        n1 = sigma * rng.standard_normal()
        n2 = sigma * rng.standard_normal()
        return X[i0] + n0, X[i0 + 1] + n1, X[i0 + 2] + n2
    return X[i0], X[i0 + 1], X[i0 + 2]


@njit
def onboard_measurements_into(X, tau, s, veh, rng, R_m):
    """DVL (water-relative velocity), gyro, AHRS attitude (noisy Euler angles, into the 3x3
    ``R_m``) and, for Remark 3, the accelerometer's v̇_r (the plant's, under the command
    being held); tuples (v_r, ω, accel), nothing allocated but the accelerometer's.
    ``s``: the SensorConfig; ``veh``: the plant's vehicle. Draws in the order DVL, gyro,
    roll, pitch, yaw, accelerometer."""
    v_r = _noisy3(X, X_VEL, rng, s.dvl_sigma)
    omega = _noisy3(X, X_RATE, rng, s.gyro_sigma)
    quat_to_rotmat_into((X[X_QUAT], X[X_QUAT + 1], X[X_QUAT + 2], X[X_QUAT + 3]), R_m)
    if s.roll_pitch_sigma > 0 or s.yaw_sigma > 0:
        roll, pitch, yaw = euler_zyx_tuple(R_m)
        roll += s.roll_pitch_sigma * rng.standard_normal()
        pitch += s.roll_pitch_sigma * rng.standard_normal()
        yaw += s.yaw_sigma * rng.standard_normal()
        rotmat_from_euler_zyx_into((roll, pitch, yaw), R_m)
    accel = (0.0, 0.0, 0.0)
    if s.use_accel:
        a = linear_acceleration(quat_to_rotmat(X[X_QUAT:X_QUAT + 4]), X[X_VEL:X_VEL + 3], X[X_RATE:X_RATE + 3], tau[0], veh)
        if s.accel_sigma > 0:
            a = a + normal3(rng, s.accel_sigma)
        accel = (a[0], a[1], a[2])
    return v_r, omega, accel


@njit
def onboard_measurements(X, tau, s, veh, rng):
    """``onboard_measurements_into`` as new arrays: (v_r, ω, R_m, accel)."""
    R_m = np.empty((3, 3))
    v_r, omega, accel = onboard_measurements_into(X, tau, s, veh, rng, R_m)
    return G.arr(v_r), G.arr(omega), R_m, G.arr(accel)


@njit
def true_position_body(X, target):
    R = quat_to_rotmat(X[X_QUAT:X_QUAT + 4])
    return matTvec(R, target - X[X_POS:X_POS + 3])


@njit
def true_position_body_t(X, target):
    """The target in the body frame, Rᵀ(target - p), as a tuple (nothing allocated)."""
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = rotmat_entries(X[X_QUAT], X[X_QUAT + 1], X[X_QUAT + 2], X[X_QUAT + 3])
    d0, d1, d2 = target[0] - X[X_POS], target[1] - X[X_POS + 1], target[2] - X[X_POS + 2]
    return (R00 * d0 + R10 * d1 + R20 * d2, R01 * d0 + R11 * d1 + R21 * d2,
            R02 * d0 + R12 * d1 + R22 * d2)


@njit
def usbl_fix_into(X, rho_ping, target, s, usbl, ut, rng, t):
    """One USBL fix from the state X at the reply's arrival: TDOA from the true geometry
    (``ut``, cfg.usbl_true) with per-receiver noise, range c_nom/c_true times the true one (or
    the one at the ping, with latency) with common-mode noise, then eqs. (4) and (24) with the
    assumed array (``usbl``, cfg.usbl). ``t``: scratch for the receivers' times of arrival.
    Returns (e as a tuple, is_outlier)."""
    e_true = true_position_body_t(X, target)
    m = ut.mount
    e_a = (e_true[0] - m[0], e_true[1] - m[1], e_true[2] - m[2])
    rho_a = norm(e_a) if rho_ping < 0.0 else rho_ping
    if s.noisy:
        times_into(e_a, ut, t)
        if s.toa_sigma > 0:
            for i in range(t.shape[0]):
                t[i] += s.toa_sigma * rng.standard_normal()
        travel = rho_a / ut.sound_speed
        if s.range_time_sigma > 0:
            travel += s.range_time_sigma * rng.standard_normal()
        rho_meas = usbl.sound_speed * travel
        e = position_from_direction_t(times_product(usbl.GB, t), rho_meas, usbl.mount)[0]
    else:
        delta, _ = measure(G.arr(e_true), ut)
        rho_meas = rho_a * (usbl.sound_speed / ut.sound_speed)
        e = G.tup(estimate_position(delta, rho_meas, usbl)[0])
    outlier = False
    if s.p_outlier > 0 and rng.random() < s.p_outlier:
        u = (rng.standard_normal(), rng.standard_normal(), rng.standard_normal())
        n = norm(u)
        e = (e[0] + s.outlier_m * u[0] / n, e[1] + s.outlier_m * u[1] / n,
             e[2] + s.outlier_m * u[2] / n)
        outlier = True
    return e, outlier


@njit
def usbl_fix(X, rho_ping, target, s, usbl, ut, rng):
    """``usbl_fix_into`` with new arrays: (e, is_outlier)."""
    e, outlier = usbl_fix_into(X, rho_ping, target, s, usbl, ut, rng,
                               np.empty(ut.receivers.shape[0]))
    return G.arr(e), outlier


@njit
def gate_accepts(e_fix, e_pred, s, sound_speed):
    """Innovation gate: accept a fix if νᵀ S⁻¹ ν <= gate_sigmas², ν = e_fix - ê. S is twice
    the fix's own covariance (the prediction ê, fed by earlier fixes through the observer's
    fast gain, errs about as much) plus gate_floor_m² I: the fix's covariance is
    ρ² P C_d P (differential mode, P = I - d dᵀ, C_d from ``direction_covariance``) plus
    (V_S σ_range)² d dᵀ (common mode). ``s``: the SensorConfig; ``sound_speed``: assumed.
    Vectors as arrays or tuples; 3x3 matrices as tuples of rows, nothing allocated."""
    nu = (e_fix[0] - e_pred[0], e_fix[1] - e_pred[1], e_fix[2] - e_pred[2])
    rho = norm(e_pred)
    d = (quotient(e_pred[0], rho), quotient(e_pred[1], rho), quotient(e_pred[2], rho))
    P = ((1.0 - d[0] * d[0], 0.0 - d[0] * d[1], 0.0 - d[0] * d[2]),
         (0.0 - d[1] * d[0], 1.0 - d[1] * d[1], 0.0 - d[1] * d[2]),
         (0.0 - d[2] * d[0], 0.0 - d[2] * d[1], 1.0 - d[2] * d[2]))
    PCP = G.mm(G.mm(P, G.rows(s.dir_cov)), P)
    sr = sound_speed * s.range_time_sigma
    f = s.gate_floor_m * s.gate_floor_m
    S = ((_covariance_entry(rho, PCP, sr, d, 0, 0) + f, _covariance_entry(rho, PCP, sr, d, 0, 1),
          _covariance_entry(rho, PCP, sr, d, 0, 2)),
         (_covariance_entry(rho, PCP, sr, d, 1, 0), _covariance_entry(rho, PCP, sr, d, 1, 1) + f,
          _covariance_entry(rho, PCP, sr, d, 1, 2)),
         (_covariance_entry(rho, PCP, sr, d, 2, 0), _covariance_entry(rho, PCP, sr, d, 2, 1),
          _covariance_entry(rho, PCP, sr, d, 2, 2) + f))
    q = G.dot(nu, G.solve(S, nu))
    return q <= s.gate_sigmas * s.gate_sigmas


@njit
def _covariance_entry(rho, PCP, sr, d, i, j):
    return 2.0 * (rho * rho * PCP[i][j] + sr * sr * d[i] * d[j])


@njit
def saturate_inplace(tau, s):
    """Clip each channel of tau to its actuator limit; returns the flags of those clipped."""
    f0 = f1 = f2 = f3 = False
    if s.saturate:
        for i in range(4):
            lim = s.max_tau[i]
            hit = tau[i] > lim or tau[i] < -lim
            if tau[i] > lim:
                tau[i] = lim
            elif tau[i] < -lim:
                tau[i] = -lim
            if i == 0:
                f0 = hit
            elif i == 1:
                f1 = hit
            elif i == 2:
                f2 = hit
            else:
                f3 = hit
    return (f0, f1, f2, f3)


@njit
def _dead_reckoning_rate(e, v_c, stage, args):
    """(ė, v̇_c) of the dead reckoning (``predict_step_t``); args = (v_r, ω), held."""
    v_r, omega = args
    return (G.sub(G.neg(G.add(v_r, v_c)), G.cross(omega, e)), G.neg(G.cross(omega, v_c)))


@njit
def predict_step_t(a, b, v_r, omega, dt):
    """Dead reckoning of the target position between fixes: ė = -v_r - v_c - S(ω)e, with the
    current the law uses, constant in NED (v̇_c = -S(ω)v_c); RK4 with v_r, ω held, from
    e = a, v_c = b (tuples). Returns (ê, v_c) after ``dt`` as tuples."""
    return rk4_pair(_dead_reckoning_rate, a, b, dt, (v_r, omega))


@njit
def predict_step(xo, v_r, omega, v_c, dt):
    """``predict_step_t`` on arrays: [ê, v_c] after ``dt`` as a new array."""
    a, b = predict_step_t((xo[0], xo[1], xo[2]), G.tup(v_c), G.tup(v_r), G.tup(omega), dt)
    out = np.empty(6)
    for i in range(3):
        out[i] = a[i]
        out[3 + i] = b[i]
    return out
