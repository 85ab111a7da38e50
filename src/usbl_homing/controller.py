"""The homing law and the current observer as an object for a user's own loop (a ROS node, a
vehicle): ``step(measurement, dt)`` in sampled form, ``derivative(measurement)`` in
continuous-time form (python-control's I/O-system idea: output map and state derivative).

The same compiled functions run inside the simulator; this module only holds the state.
"""

from dataclasses import dataclass

import numpy as np

from .homing import guard_current, homing_law, initial_free_direction, reference_velocity
from .observer import observer_derivative, observer_step
from .sensors import predict_step
from .rotations import cross, matTvec, quat_to_rotmat, rotate_vector
from .runner import gain_arrays
from .simulation import ESTIMATE_RATES
from .usbl import estimate_position
from .vehicle import ParameterError


@dataclass(frozen=True)
class Measurement:
    """One sample of the onboard sensors (body frame, SI units).

    ``tdoa_s``: the M = N(N-1)/2 TDOA of Section III, pairs (1,2), (1,3), ..., (N-1,N), or
    None when no USBL fix came this sample (the law then runs on the prediction ê);
    ``range_m``: range from the array's acoustic centre; ``velocity_water_mps``: DVL
    water-track velocity v_r; ``angular_velocity_radps``: gyro ω; ``attitude_quat``:
    AHRS body-to-NED quaternion [w, x, y, z]; ``current_ned_mps``: the current, when the law
    is told it ("known" mode), with, for a current that varies, its first and second time
    derivatives in NED ``current_rate_ned_mps2`` and ``current_accel_ned_mps3`` (zero when
    not given: a current constant in NED)."""

    tdoa_s: np.ndarray
    range_m: float
    velocity_water_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    attitude_quat: np.ndarray
    current_ned_mps: np.ndarray = None
    current_rate_ned_mps2: np.ndarray = None
    current_accel_ned_mps3: np.ndarray = None


@dataclass(frozen=True)
class Command:
    """The law's output: ``tau = [τ_u (N), τ_p, τ_q, τ_r (N m)]``, error variables z and V2."""

    tau: np.ndarray
    z: np.ndarray
    V2: float
    position_body_m: np.ndarray  # e of eq. (24)
    current_body_mps: np.ndarray  # the current the law used
    current_guarded: bool


def _vector3(name, value):
    """``value`` as a finite 3-vector, or a ParameterError naming ``name``."""
    try:
        x = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        x = None
    if x is None or x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ParameterError(name, f"must be 3 finite numbers (NED), got {value!r}")
    return x


class HomingController:
    """Sensor-based homing law (eqs. 6-13 / 20-22) with, optionally, the current observer (25).

    ``current``: "none" (Section IV), "known" (Section V-A: the measurement carries the
    current) or "observer" (Sections V-B/C). ``estimate_rate`` (observer): the rate of v̂_c
    fed to the law, "certainty-equivalence" (-S(ω)v̂_c) or "observer" (the whole rate of
    (25)), as ``[observer] estimate_rate``. The internal state is d2 (the free direction),
    the quaternion-sign reference, and for the observer ê and v̂_c.
    """

    def __init__(self, gains, vehicle, array, current="none", k_obs=10.0,
                 current_estimate0=None, free_direction="level",
                 estimate_rate="certainty-equivalence"):
        if current not in ("none", "known", "observer"):
            raise ParameterError("current", f"must be 'none', 'known' or 'observer', got "
                                            f"{current!r}")
        if estimate_rate not in ESTIMATE_RATES:
            raise ParameterError("estimate_rate", f"must be 'certainty-equivalence' or "
                                                  f"'observer', got {estimate_rate!r}")
        if not k_obs > 0:
            raise ParameterError("k_obs", f"must be > 0, got {k_obs}")
        self.gains = gain_arrays(gains)
        self.vehicle = vehicle.arrays()
        self.usbl = array.arrays()
        self.current = current
        self.estimate_rate = estimate_rate
        self.k_obs = float(k_obs)
        self._vc0 = np.zeros(3) if current_estimate0 is None else np.asarray(
            current_estimate0, float)
        self.free_direction = free_direction  # "level", "minimal-rotation" or a vector (d20)
        self.d2 = None
        self.q_ref = np.array([1.0, 0.0, 0.0, 0.0])
        self.observer_state = None

    @classmethod
    def from_scenario(cls, sc):
        return cls(sc.gains, sc.law_vehicle, sc.array, sc.current_mode, sc.k_obs,
                   sc.current_estimate0_body, sc.free_direction0, sc.estimate_rate)

    def _inputs(self, m):
        R = quat_to_rotmat(np.asarray(m.attitude_quat, float))
        v_r = np.asarray(m.velocity_water_mps, float)
        omega = np.asarray(m.angular_velocity_radps, float)
        fix = m.tdoa_s is not None
        if fix:
            tdoa = np.asarray(m.tdoa_s, float)
            if tdoa.shape != (self.usbl.H_R.shape[0],):
                raise ParameterError("tdoa_s", f"must hold {self.usbl.H_R.shape[0]} TDOA for "
                                               f"{self.usbl.receivers.shape[0]} receivers")
            e, d, rho = estimate_position(tdoa, float(m.range_m), self.usbl)
        elif self.observer_state is None:
            raise ParameterError("tdoa_s", "the first measurement must carry a USBL fix")
        else:  # between fixes: the prediction ê (dead reckoning or the observer's)
            e = self.observer_state[0:3].copy()
            rho = float(np.linalg.norm(e))
            d = e / rho
        if self.observer_state is None:
            self.observer_state = np.concatenate([e, self._vc0])
        zero = np.zeros(3)
        guard = self.current == "observer"
        c_rate = c_accel = zero
        if self.current == "known":
            if m.current_ned_mps is None:
                raise ParameterError("current_ned_mps", "required when current = 'known'")
            v_c = matTvec(R, np.asarray(m.current_ned_mps, float))
            if m.current_rate_ned_mps2 is not None:
                c_rate = matTvec(R, _vector3("current_rate_ned_mps2", m.current_rate_ned_mps2))
            if m.current_accel_ned_mps3 is not None:
                c_accel = matTvec(R, _vector3("current_accel_ned_mps3",
                                              m.current_accel_ned_mps3))
        elif self.current == "observer":
            v_c = self.observer_state[3:6].copy()
            if self.estimate_rate == "observer" and fix:  # the rate of (25), as law_current
                e_til = e - self.observer_state[0:3]
                c_rate = -e_til
        else:
            v_c = zero
        if self.d2 is None:  # first sample: d20 (see homing.initial_free_direction)
            if isinstance(self.free_direction, str):
                Vd = self.gains.Vd
                used = v_c
                if guard or np.linalg.norm(v_c) >= Vd:
                    used = guard_current(v_c, zero, Vd, self.gains.current_limit)[0]
                r1 = reference_velocity(d, used, Vd)[0] / Vd  # R_e's first column, (6)/(20)
                self.d2 = initial_free_direction(r1, R, self.free_direction == "level")
            else:
                self.d2 = np.asarray(self.free_direction, float).copy()
        vc_rates = (c_rate, c_accel, guard)
        return e, d, rho, R, v_r, omega, v_c, vc_rates, fix

    def _law(self, m):
        e, d, rho, R, v_r, omega, v_c, (c_rate, c_accel, guard), fix = self._inputs(m)
        tau, omega_g, q, z, V2, _, _, guarded = homing_law(
            d, rho, v_r, v_c, c_rate, c_accel, omega, R, self.d2, self.q_ref, self.gains,
            self.vehicle, np.zeros(3), False, guard)
        cmd = Command(tau=tau, z=z, V2=float(V2), position_body_m=e, current_body_mps=v_c,
                      current_guarded=bool(guarded))
        return cmd, omega_g, q, e, v_r, omega, v_c, fix

    def step(self, measurement, dt):
        """The command for this sample; then the internal state is advanced over ``dt`` (s)
        as the command is held: d2 <- exp(S(ω_g) dt) d2, and the observer (25) by RK4, or,
        without a fix this sample (``tdoa_s=None``), the prediction ê by dead reckoning, as
        the simulator's sampled mode does."""
        cmd, omega_g, q, e, v_r, omega, v_c, fix = self._law(measurement)
        self.d2 = rotate_vector(omega_g * dt, self.d2)
        if fix and self.current == "observer":
            self.observer_state = observer_step(self.observer_state, e, v_r, omega,
                                                self.k_obs, dt)
        elif fix:
            self.observer_state = predict_step(e, v_r, omega, v_c, dt)
        else:
            self.observer_state = predict_step(self.observer_state, v_r, omega, v_c, dt)
        self.q_ref = q
        return cmd

    def derivative(self, measurement):
        """Continuous-time form: (command, d/dt of [d2, ê, v̂_c]); the state is not changed."""
        cmd, omega_g, q, e, v_r, omega, v_c, fix = self._law(measurement)
        dstate = np.zeros(9)
        dstate[0:3] = cross(omega_g, self.d2)
        if self.current == "observer":
            dstate[3:9] = observer_derivative(self.observer_state, e, v_r, omega, self.k_obs)
        return cmd, dstate


class CurrentObserver:
    """The GES current observer (25) on its own, for a user's loop: ``step(e, v_r, ω, dt)``
    (sampled, inputs held over dt) and ``derivative(e, v_r, ω)`` (continuous-time form).
    ``e`` is the target position in the body frame (eq. 24), ``v_r`` the DVL water-relative
    velocity, ``ω`` the gyro rate. State: [ê, v̂_c], initialised with ê(0) = e(0) and
    v̂_c(0) = ``current_estimate0`` (zero by default)."""

    def __init__(self, k_obs=10.0, current_estimate0=None):
        if not (np.isfinite(k_obs) and k_obs > 0):
            raise ParameterError("k_obs", f"must be > 0 (Theorem 2), got {k_obs}")
        self.k_obs = float(k_obs)
        self._vc0 = np.zeros(3) if current_estimate0 is None else np.asarray(
            current_estimate0, float)
        self.state = None

    def _init(self, e):
        if self.state is None:
            self.state = np.concatenate([np.asarray(e, float), self._vc0])

    @property
    def current_body(self):
        return None if self.state is None else self.state[3:6].copy()

    def derivative(self, e, v_r, omega):
        self._init(e)
        return observer_derivative(self.state, np.asarray(e, float), np.asarray(v_r, float),
                                   np.asarray(omega, float), self.k_obs)

    def step(self, e, v_r, omega, dt):
        self._init(e)
        self.state = observer_step(self.state, np.asarray(e, float), np.asarray(v_r, float),
                                   np.asarray(omega, float), self.k_obs, dt)
        return self.current_body
