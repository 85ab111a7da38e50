"""Onboard sensors and the acoustic link in sampled mode: seeded noise (paper simulation 3),
USBL pings with acoustic latency, dropouts, outliers, an innovation gate, sound-speed and
mounting errors, and the accelerometer of Remark 3. All randomness comes from the run's one
``numpy.random.Generator``.

The array the physics uses (``cfg.usbl_true``: misaligned receivers, true sound speed) may
differ from the one the estimator assumes (``cfg.usbl``).
"""

from collections import namedtuple

import numpy as np

from . import vec3 as V
from ._jit import njit
from .rotations import (dot3, euler_zyx_from_rotmat, matmul3, matTvec, norm3,
                        quat_to_rotmat, rotmat_from_euler_zyx, solve3)
from .usbl import estimate_position, estimate_position_from_times, measure, times_into
from .vehicle import linear_acceleration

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

# Indices into the metrics array returned by the run.
M_PATH, M_EFFORT, M_PEAK, M_SAT, M_SAT_ANY = 0, 1, 5, 9, 13
M_PINGS, M_DROPPED, M_RECEIVED, M_USED, M_REJECTED = 14, 15, 16, 17, 18
M_OUTLIERS, M_OUTLIERS_REJECTED, M_GOOD_REJECTED, M_T_REACH = 19, 20, 21, 22
N_METRICS = 23

# Link state: [pending, t_ping, t_arrival, rho_ping, have_fix, t_fix, e_fix (3), outlier,
# consecutive rejections]
N_LINK = 11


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
    i, j = array.pairs
    B = np.zeros((i.size, array.n_receivers))
    B[np.arange(i.size), i] = 1.0
    B[np.arange(i.size), j] = -1.0
    G = array.direction_matrix
    return toa_sigma ** 2 * (G @ B @ B.T @ G.T)


@njit
def normal3(rng, sigma):
    out = np.empty(3)
    for i in range(3):
        out[i] = sigma * rng.standard_normal()
    return out


@njit
def onboard_measurements(X, tau, s, veh, rng):
    """DVL (water-relative velocity), gyro, AHRS attitude (noisy Euler angles) and, for
    Remark 3, the accelerometer's v̇_r (the plant's, under the command being held).
    ``s``: the SensorConfig; ``veh``: the plant's vehicle."""
    R = quat_to_rotmat(X[3:7])
    v_r = X[7:10] + normal3(rng, s.dvl_sigma) if s.dvl_sigma > 0 else X[7:10].copy()
    omega = X[10:13] + normal3(rng, s.gyro_sigma) if s.gyro_sigma > 0 else X[10:13].copy()
    if s.roll_pitch_sigma > 0 or s.yaw_sigma > 0:
        eul = euler_zyx_from_rotmat(R)
        eul[0] += s.roll_pitch_sigma * rng.standard_normal()
        eul[1] += s.roll_pitch_sigma * rng.standard_normal()
        eul[2] += s.yaw_sigma * rng.standard_normal()
        R_m = rotmat_from_euler_zyx(eul)
    else:
        R_m = R
    accel = np.zeros(3)
    if s.use_accel:
        accel = linear_acceleration(R, X[7:10], X[10:13], tau[0], veh)
        if s.accel_sigma > 0:
            accel = accel + normal3(rng, s.accel_sigma)
    return v_r, omega, R_m, accel


@njit
def true_position_body(X, target):
    R = quat_to_rotmat(X[3:7])
    return matTvec(R, target - X[0:3])


@njit
def usbl_fix(X, rho_ping, target, s, usbl, ut, rng):
    """One USBL fix from the state X at the reply's arrival: TDOA from the true geometry
    (``ut``, cfg.usbl_true) with per-receiver noise, range c_nom/c_true times the true one (or
    the one at the ping, with latency) with common-mode noise, then eqs. (4) and (24) with the
    assumed array (``usbl``, cfg.usbl). Returns (e, is_outlier)."""
    e_true = true_position_body(X, target)
    e_a = e_true - ut.mount
    rho_a = norm3(e_a) if rho_ping < 0.0 else rho_ping
    if s.noisy:
        n = ut.receivers.shape[0]
        t = np.empty(n)
        times_into(e_a, ut, t)
        if s.toa_sigma > 0:
            for i in range(n):
                t[i] += s.toa_sigma * rng.standard_normal()
        travel = rho_a / ut.sound_speed
        if s.range_time_sigma > 0:
            travel += s.range_time_sigma * rng.standard_normal()
        rho_meas = usbl.sound_speed * travel
        e, d, rho = estimate_position_from_times(t, rho_meas, usbl)
    else:
        delta, _ = measure(e_true, ut)
        rho_meas = rho_a * (usbl.sound_speed / ut.sound_speed)
        e, d, rho = estimate_position(delta, rho_meas, usbl)
    outlier = False
    if s.p_outlier > 0 and rng.random() < s.p_outlier:
        u = normal3(rng, 1.0)
        e = e + s.outlier_m * u / norm3(u)
        outlier = True
    return e, outlier


@njit
def gate_accepts(e_fix, e_pred, s, sound_speed):
    """Innovation gate: accept a fix if νᵀ S⁻¹ ν <= gate_sigmas², ν = e_fix - ê. S is twice
    the fix's own covariance (the prediction ê, fed by earlier fixes through the observer's
    fast gain, errs about as much) plus gate_floor_m² I: the fix's covariance is
    ρ² P C_d P (differential mode, P = I - d dᵀ, C_d from ``direction_covariance``) plus
    (V_S σ_range)² d dᵀ (common mode). ``s``: the SensorConfig; ``sound_speed``: assumed."""
    nu = e_fix - e_pred
    rho = norm3(e_pred)
    d = e_pred / rho
    P = np.eye(3)
    for i in range(3):
        for j in range(3):
            P[i, j] -= d[i] * d[j]
    sr = sound_speed * s.range_time_sigma
    PCP = matmul3(matmul3(P, s.dir_cov), P)
    S = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            S[i, j] = 2.0 * (rho * rho * PCP[i, j] + sr * sr * d[i] * d[j])
        S[i, i] += s.gate_floor_m * s.gate_floor_m
    q = dot3(nu, solve3(S, nu))
    return q <= s.gate_sigmas * s.gate_sigmas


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
def _dead_reckoning_rate(e, v_c, v_r, omega):
    return (V.sub(V.neg(V.add(v_r, v_c)), V.cross(omega, e)), V.neg(V.cross(omega, v_c)))


@njit
def predict_step(xo, v_r, omega, v_c, dt):
    """Dead reckoning of the target position between fixes: ė = -v_r - v_c - S(ω)e, with the
    current the law uses, constant in NED (v̇_c = -S(ω)v_c); RK4 with v_r, ω held.
    Returns [ê, v_c] after ``dt``."""
    v_r = V.tup(v_r)
    omega = V.tup(omega)
    a = (xo[0], xo[1], xo[2])
    b = V.tup(v_c)
    h = 0.5 * dt
    ka1, kb1 = _dead_reckoning_rate(a, b, v_r, omega)
    ka2, kb2 = _dead_reckoning_rate(V.axpy(h, ka1, a), V.axpy(h, kb1, b), v_r, omega)
    ka3, kb3 = _dead_reckoning_rate(V.axpy(h, ka2, a), V.axpy(h, kb2, b), v_r, omega)
    ka4, kb4 = _dead_reckoning_rate(V.axpy(dt, ka3, a), V.axpy(dt, kb3, b), v_r, omega)
    out = np.empty(6)
    for i in range(3):
        out[i] = a[i] + dt / 6.0 * (ka1[i] + 2.0 * ka2[i] + 2.0 * ka3[i] + ka4[i])
        out[3 + i] = b[i] + dt / 6.0 * (kb1[i] + 2.0 * kb2[i] + 2.0 * kb3[i] + kb4[i])
    return out
