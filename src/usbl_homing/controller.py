"""The homing law and the current observer as an object for a user's own loop (a ROS node, a
vehicle): ``step(measurement, dt)`` in sampled form, ``derivative(measurement)`` in
continuous-time form (python-control's I/O-system idea: output map and state derivative).

The same compiled functions run inside the simulator; this module only holds the state and
checks every input in Python before any compiled code sees it (shapes, finiteness, ranges), so
a wrong-length vector or a NaN is a ``ValueError`` naming the argument, never an
out-of-bounds read, and a refused call leaves the controller's state as it was.
"""

from dataclasses import dataclass

import numpy as np

from .core.jit import record_of
from .control.baselines import LAW_BATISTA, N_BASELINE_STATE, default_baseline_gains
from .checks import TOL, free_direction, loop_radii, sampled_observer_matrix, spectral_radius
from .control.step import (A_E, A_GUARDED, A_RHO, A_VC_USED, C_INSIDE, C_STARTED,
                   CURRENT_MODES, ESTIMATE_RATES, FREE_GIVEN, FREE_LEVEL, FREE_MINIMAL,
                   N_AUX, N_COUNTERS, N_X, X_D2, X_E, X_VC, StepConfig, VehicleState,
                   continuous_arrays, control_step_arrays)
from .core.geometry import norm as norm3, quat_to_rotmat
from .control.homing import gain_arrays, guard_current, reference_velocity
from .control.observer import observer_derivative, observer_step
from .sensing.sensors import no_sensor_noise
from .model.usbl import estimate_position
from .model.vehicle import VEHICLE_FIELDS, ParameterError
from .scenario import FIELD

# A quaternion further than this from unit norm is refused (float32 sources pass).
QUAT_NORM_TOLERANCE = 1e-6


def _vector(name, value, n):
    """``value`` as a finite float64 array of shape (n,), or a ValueError naming ``name``."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be {n} finite numbers, got {value!r}") from None
    if a.shape != (n,):
        raise ParameterError(name, f"must be {n} finite numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(name, f"must be finite, got {a.tolist()}")
    return a


# Bounds of the step API's inputs, from the loader's field table (scenario.FIELDS), so a
# value the loader would refuse in a scenario is refused here too, naming the argument:
# name -> (low, high, unit, what they come from).
def _bounds():
    def rng(key, scale=1.0):
        f = FIELD[key]
        return f.low * scale, f.high * scale, f.unit, key

    pos = FIELD["target.position_ned_m"]
    span = pos.high - pos.low  # a fix: the target minus the vehicle, each in its box
    n_max = FIELD["array.receivers_m"]
    baseline = (n_max.high - n_max.low) * np.sqrt(3.0)  # the widest receiver pair
    b = {
        "velocity_water_mps": rng("initial.velocity_body_mps"),
        "angular_velocity_radps": rng("initial.angular_velocity_body_radps"),
        "current_ned_mps": rng("current.velocity_ned_mps"),
        "current_estimate0": rng("observer.initial_current_body_mps"),
        # no field: the Gym observation's box (1 g, and 1 g/s)
        "current_rate_ned_mps2": (-10.0, 10.0, "m/s^2", "a bound of 1 g"),
        "current_accel_ned_mps3": (-10.0, 10.0, "m/s^3", "a bound of 1 g/s"),
        "position_body_m": (-span, span, "m", "target.position_ned_m - "
                                              "initial.position_ned_m"),
        "target_position_ned_m": rng("target.position_ned_m"),
        "vehicle_position_ned_m": rng("initial.position_ned_m"),
        "mount_position_m": rng("array.mount_position_m"),
        "range_m": (RANGE_MIN, span * np.sqrt(3.0), "m", "the diagonal of the positions' box"),
        "tdoa_s": (-baseline / FIELD["array.sound_speed_mps"].low,
                   baseline / FIELD["array.sound_speed_mps"].low, "s",
                   "array.receivers_m over array.sound_speed_mps"),
        "fix_age_s": (0.0, FIELD["simulation.t_max_s"].high, "s", "simulation.t_max_s"),
        "dt": rng("simulation.control_period_s"),
        "k_obs": rng("observer.k_obs"),
        "free_direction": rng("initial.free_direction_body"),
    }
    b.update(e=b["position_body_m"], v_r=b["velocity_water_mps"],
             omega=b["angular_velocity_radps"])
    return b


RANGE_MIN = 1e-6  # m: the direction d = e / ρ of a shorter fix is not computed reliably
_BOUNDS = {}


def _in_bounds(name, a):
    """``a`` (finite) within the bounds of ``name``, or a ValueError naming it."""
    if not _BOUNDS:
        _BOUNDS.update(_bounds())
    lo, hi, unit, source = _BOUNDS[name]
    arr = np.atleast_1d(a)
    if np.any(arr < lo) or np.any(arr > hi):
        each = "each value " if np.ndim(a) else ""
        shown = ("[" + ", ".join(f"{x:.6g}" for x in arr) + "]" if arr.size <= 8 else
                 f"{arr.size} values up to {float(np.max(np.abs(arr))):.6g}")
        raise ParameterError(name, f"{each}must be in [{lo:g}, {hi:g}] {unit} (the range of "
                                   f"{source}), got {shown if np.ndim(a) else f'{float(a):g}'}")
    return a


def _bounded(name, value, n):
    """``_vector`` within the bounds of ``name``."""
    return _in_bounds(name, _vector(name, value, n))


def _finite(name, value, positive=False):
    """``value`` as a finite float (and > 0 with ``positive``), or a ValueError naming it."""
    what = "a finite number > 0" if positive else "a finite number"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be {what}, got {value!r}") from None
    if not np.isfinite(x) or (positive and not x > 0.0):
        raise ParameterError(name, f"must be {what}, got {x}")
    return x


def _positive(name, value):
    return _finite(name, value, positive=True)


def direction_from_bearing_elevation(bearing_rad, elevation_rad):
    """Unit direction in the array frame (axes parallel to the body's FRD axes) from a bearing
    (about +z, from +x toward +y: starboard positive) and an elevation (from the x-y plane
    toward +z: positive *below* the array on an FRD body):
    d = [cos(el) cos(br), cos(el) sin(br), sin(el)]."""
    br = _finite("bearing_rad", bearing_rad)
    el = _finite("elevation_rad", elevation_rad)
    if abs(el) > np.pi / 2:
        raise ParameterError("elevation_rad", f"must be in [-pi/2, pi/2], got {el}")
    return np.array([np.cos(el) * np.cos(br), np.cos(el) * np.sin(br), np.sin(el)])


@dataclass(frozen=True)
class Measurement:
    """One sample of the onboard sensors (body frame FRD, SI units), checked on creation.

    The USBL part is one of: ``tdoa_s`` with ``range_m`` (the M = N(N-1)/2 TDOA of Section III,
    pairs (1,2), (1,3), ..., (N-1,N), and the range from the array's acoustic centre), or
    ``position_body_m`` (the fix e of eq. (24): the transponder about the body origin, as a
    USBL's own solution gives it; see ``from_fix`` and the other constructors), or neither
    (no fix this sample: the law then runs on its prediction ê).
    ``velocity_water_mps``: DVL water-track velocity v_r; ``angular_velocity_radps``: gyro ω;
    ``attitude_quat``: AHRS body-to-NED unit quaternion [w, x, y, z]; ``current_ned_mps``: the
    current, when the law is told it ("known" mode), with, for a current that varies, its
    first and second time derivatives in NED ``current_rate_ned_mps2`` and
    ``current_accel_ned_mps3`` (zero when not given: a current constant in NED);
    ``fix_age_s``: how long before this sample the fix was taken (s, >= 0; the law brings
    it forward, as the simulator does)."""

    tdoa_s: np.ndarray
    range_m: float
    velocity_water_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    attitude_quat: np.ndarray
    current_ned_mps: np.ndarray = None
    current_rate_ned_mps2: np.ndarray = None
    current_accel_ned_mps3: np.ndarray = None
    position_body_m: np.ndarray = None
    fix_age_s: float = 0.0

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        if self.tdoa_s is not None:
            if self.position_body_m is not None:
                raise ParameterError("position_body_m", "give either tdoa_s (with range_m) or "
                                                        "position_body_m, not both")
            try:
                tdoa = np.array(self.tdoa_s, dtype=float)
            except (TypeError, ValueError):
                raise ParameterError("tdoa_s", "must be a vector of finite numbers") from None
            if tdoa.ndim != 1 or tdoa.size == 0 or not np.all(np.isfinite(tdoa)):
                raise ParameterError("tdoa_s", f"must be a vector of finite numbers, got "
                                               f"shape {tdoa.shape}")
            put("tdoa_s", _in_bounds("tdoa_s", tdoa))
            put("range_m", _in_bounds("range_m", _positive("range_m", self.range_m)))
        elif self.range_m is not None:
            raise ParameterError("range_m", "given without tdoa_s (use position_body_m or "
                                            "from_fix for a position fix)")
        if self.position_body_m is not None:
            e = _bounded("position_body_m", self.position_body_m, 3)
            if not norm3(e) >= RANGE_MIN:  # as the law computes ρ (nonzero, no underflow)
                raise ParameterError("position_body_m", f"its range must be at least "
                                                        f"{RANGE_MIN:g} m, got {norm3(e):.3g}")
            put("position_body_m", e)
        put("velocity_water_mps", _bounded("velocity_water_mps", self.velocity_water_mps, 3))
        put("angular_velocity_radps",
            _bounded("angular_velocity_radps", self.angular_velocity_radps, 3))
        q = _vector("attitude_quat", self.attitude_quat, 4)
        n = np.linalg.norm(q)
        if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
            raise ParameterError("attitude_quat", f"must be a unit quaternion [w, x, y, z], "
                                                  f"got norm {n:.9g}")
        put("attitude_quat", q)
        for name in ("current_ned_mps", "current_rate_ned_mps2", "current_accel_ned_mps3"):
            if getattr(self, name) is not None:
                put(name, _bounded(name, getattr(self, name), 3))
        age = _finite("fix_age_s", self.fix_age_s)
        if age < 0.0:
            raise ParameterError("fix_age_s", f"must be >= 0 s, got {age}")
        put("fix_age_s", _in_bounds("fix_age_s", age))

    @property
    def has_fix(self):
        return self.tdoa_s is not None or self.position_body_m is not None

    @classmethod
    def from_fix(cls, position_body_m, velocity_water_mps, angular_velocity_radps,
                 attitude_quat, current_ned_mps=None, fix_age_s=0.0, **current_rates):
        """A sample with the USBL fix as a position: e of eq. (24), the transponder in the
        body frame about the body origin (the array's lever arm already removed), m.
        ``position_body_m=None``: no fix this sample. ``current_rates``: optionally
        ``current_rate_ned_mps2``, ``current_accel_ned_mps3``."""
        return cls(None, None, velocity_water_mps, angular_velocity_radps, attitude_quat,
                   current_ned_mps, position_body_m=position_body_m, fix_age_s=fix_age_s,
                   **current_rates)

    @classmethod
    def from_bearing_elevation(cls, bearing_rad, elevation_rad, range_m, velocity_water_mps,
                               angular_velocity_radps, attitude_quat, *, mount_position_m,
                               current_ned_mps=None):
        """A sample from a USBL that outputs bearing, elevation and range in its own frame
        (axes parallel to the body's; see ``direction_from_bearing_elevation``), the range
        from the array's acoustic centre. ``mount_position_m``: where that centre sits in
        the body frame (the lever arm, m); e = ρ_a d_a + mount (eq. 24 about the body
        origin)."""
        d_a = direction_from_bearing_elevation(bearing_rad, elevation_rad)
        rho_a = _in_bounds("range_m", _positive("range_m", range_m))
        mount = _bounded("mount_position_m", mount_position_m, 3)
        return cls.from_fix(rho_a * d_a + mount, velocity_water_mps, angular_velocity_radps,
                            attitude_quat, current_ned_mps)

    @classmethod
    def from_ned_fix(cls, target_position_ned_m, vehicle_position_ned_m, velocity_water_mps,
                     angular_velocity_radps, attitude_quat, current_ned_mps=None):
        """A sample from a USBL/INS that gives the transponder's and the vehicle's (body
        origin's) positions in NED: e = Rᵀ (p_target - p_vehicle), R from the attitude."""
        p_t = _bounded("target_position_ned_m", target_position_ned_m, 3)
        p_v = _bounded("vehicle_position_ned_m", vehicle_position_ned_m, 3)
        q = _vector("attitude_quat", attitude_quat, 4)
        return cls.from_fix(quat_to_rotmat(q).T @ (p_t - p_v), velocity_water_mps,
                            angular_velocity_radps, q, current_ned_mps)


@dataclass(frozen=True)
class Command:
    """The law's output: ``tau = [τ_u (N), τ_p, τ_q, τ_r (N m)]`` (after the actuator limits,
    if the controller has them), error variables z and V2. ``clipped``: per channel, whether
    the limit clipped it; ``tau_law``: the law's value before clipping.
    ``current_body_mps``: the current the law used, after the estimate guard (eq. 27: scaled
    back to ``current_limit`` V_d when ``current_guarded``); ``current_estimate_body_mps``:
    the current before the guard (the observer's v̂_c, the known current, or zero)."""

    tau: np.ndarray
    z: np.ndarray
    V2: float
    position_body_m: np.ndarray  # e of eq. (24): the fix, or the prediction ê
    current_body_mps: np.ndarray  # the current the law used (after the guard)
    current_guarded: bool
    fix_used: bool = True  # False: the law ran on its prediction (no fix this sample)
    clipped: tuple = (False, False, False, False)
    tau_law: np.ndarray = None
    current_estimate_body_mps: np.ndarray = None  # before the guard
    stop_count: int = 0  # the stop rule's count of consecutive fixes inside after this sample

    @property
    def range_m(self):
        return float(np.linalg.norm(self.position_body_m))


class HomingController:
    """Sensor-based homing law (eqs. 6-13 / 20-22) with, optionally, the current observer (25).

    ``current``: "none" (Section IV), "known" (Section V-A: the measurement carries the
    current) or "observer" (Sections V-B/C). ``estimate_rate`` (observer): the rate of v̂_c
    fed to the law, "certainty-equivalence" (-S(ω)v̂_c) or "observer" (the whole rate of
    (25)), as ``[observer] estimate_rate``. The internal state is d2 (the free direction),
    the quaternion-sign reference, and ê with v̂_c (the observer's, or the prediction between
    fixes). ``max_force_N`` / ``max_torque_Nm`` (optional): actuator limits; each channel of τ
    is then clipped to ±limit (``Command.clipped`` says which were), as the simulator's
    ``[actuators] saturation``. ``reset()`` returns to the state at construction.
    """

    def __init__(self, gains, vehicle, array, current="none", k_obs=10.0,
                 current_estimate0=None, free_direction="level",
                 estimate_rate="certainty-equivalence", max_force_N=None, max_torque_Nm=None):
        if current not in ("none", "known", "observer"):
            raise ParameterError("current", f"must be 'none', 'known' or 'observer', got "
                                            f"{current!r}")
        if estimate_rate not in ESTIMATE_RATES:
            raise ParameterError("estimate_rate", f"must be 'certainty-equivalence' or "
                                                  f"'observer', got {estimate_rate!r}")
        self.estimate_rate = estimate_rate
        self.k_obs = _in_bounds("k_obs", _positive("k_obs", k_obs))
        self.gains = gain_arrays(gains)
        self.vehicle = vehicle.arrays()
        self.usbl = array.arrays()
        self.current = current
        self._vc0 = (np.zeros(3) if current_estimate0 is None
                     else _bounded("current_estimate0", current_estimate0, 3))
        self._law_model = (gains, vehicle)  # for the sampled-loop checks of a step's dt
        self._dt_checked = {}
        if isinstance(free_direction, str):
            if free_direction not in ("level", "minimal-rotation"):
                raise ParameterError("free_direction", f"must be 'level', 'minimal-rotation' "
                                                       f"or 3 numbers, got {free_direction!r}")
            self.free_direction = free_direction
        else:
            d20 = _bounded("free_direction", free_direction, 3)
            if not np.linalg.norm(d20) > 0:
                raise ParameterError("free_direction", "must be nonzero")
            self.free_direction = d20
        self.stop_radius_m, self.stop_confirmations = 0.0, 1  # set_stop_rule
        self.limits = None
        if max_force_N is not None or max_torque_Nm is not None:
            f = np.inf if max_force_N is None else _positive("max_force_N", max_force_N)
            t = np.full(3, np.inf) if max_torque_Nm is None else np.array(max_torque_Nm, float)
            if t.shape != (3,) or np.any(np.isnan(t)) or np.any(t <= 0):
                raise ParameterError("max_torque_Nm", f"must be 3 numbers > 0 (or inf), got "
                                                      f"{np.asarray(max_torque_Nm).tolist()}")
            self.limits = np.concatenate([[f], t])
            self._saturation = no_sensor_noise(self.limits)._replace(saturate=True)
        self.reset()

    def _dt_problem(self, dt):
        """None, or what makes ``dt`` unstable as a control period: the loader's sampled-loop
        checks (checks.loop_radii, a fix at every call), each spectral radius at most 1."""
        gains, vehicle = self._law_model
        radii = loop_radii(gains, vehicle, dt, self.k_obs if self.current == "observer"
                           else None)
        names = {"controller.k1": "k1", "controller.K2": "K2, K3 (Appendix E)",
                 "observer.k_obs": "k_obs"}
        for name, r in radii.items():
            if r > 1.0 + TOL:
                return (f"the sampled loop of {names[name]} held over dt = {dt:g} s has a "
                        f"discrete closed loop of spectral radius {r:.4g} > 1 (unstable); use "
                        "a shorter dt")
        return None

    def _check_dt(self, dt):
        """``dt`` (s) as the loader checks a control period: in its field's range, and
        within the sampled loop's stability limits; a ValueError naming dt otherwise."""
        dt = _in_bounds("dt", _positive("dt", dt))
        if dt not in self._dt_checked:
            if len(self._dt_checked) > 64:  # a loop with jittered dt: keep the memo small
                self._dt_checked.clear()
            self._dt_checked[dt] = self._dt_problem(dt)
        if self._dt_checked[dt] is not None:
            raise ParameterError("dt", self._dt_checked[dt])
        return dt

    def reset(self):
        """Forget every sample: the next ``step`` starts as the first one did."""
        self._state = _new_state(self._vc0)
        self._d2_start = None
        self._cfg = None

    def _config(self):
        """The control step's StepConfig (control_step.py) for this controller, built once."""
        if self._cfg is None:
            self._cfg = self._make_config()
        return self._cfg

    def _make_config(self):
        if isinstance(self.free_direction, str):
            free_mode = FREE_LEVEL if self.free_direction == "level" else FREE_MINIMAL
            d20 = np.zeros(3)
        else:
            free_mode, d20 = FREE_GIVEN, self.free_direction
        if self._d2_start is not None:  # a d2 set before the first sample (``d2 = ...``)
            free_mode, d20 = FREE_GIVEN, self._d2_start
        sensors = self._saturation if self.limits is not None else no_sensor_noise()
        return StepConfig(
            current_mode=CURRENT_MODES[self.current],
            estimate_rate=ESTIMATE_RATES[self.estimate_rate], law=LAW_BATISTA,
            k_obs=self.k_obs, gains=record_of(self.gains)[0],
            veh_law=record_of(self.vehicle, VEHICLE_FIELDS)[0],
            baseline=default_baseline_gains(), sensors=record_of(sensors)[0],
            sound_speed=float(self.usbl.sound_speed), vc0=self._vc0,
            free_mode=free_mode, d20=np.asarray(d20, float), stop_radius=self.stop_radius_m)

    def set_stop_rule(self, stop_radius_m, stop_confirmations=1):
        """The stop rule (control_step.stop_count): the vehicle believes it has arrived after
        ``stop_confirmations`` consecutive fixes closer than ``stop_radius_m``
        (``Command.stop_count``, ``believes_arrived``). Off (radius 0) until set."""
        self.stop_radius_m = _finite("stop_radius_m", stop_radius_m)
        n = int(stop_confirmations)
        if n < 1:
            raise ParameterError("stop_confirmations", f"must be an integer >= 1, got {n}")
        self.stop_confirmations = n
        self._cfg = None

    @property
    def believes_arrived(self):
        """The stop rule's verdict after the last sample (see ``set_stop_rule``)."""
        return bool(self._state.counters[C_INSIDE] >= self.stop_confirmations
                    and self.stop_radius_m > 0.0)

    @property
    def started(self):
        return bool(self._state.counters[C_STARTED])

    @property
    def d2(self):
        """The free direction d2 (body), None before the first sample."""
        return self._state.x[X_D2:X_D2 + 3].copy() if self.started else self._d2_start

    @d2.setter
    def d2(self, value):
        value = _vector("d2", value, 3)
        if self.started:
            self._state.x[X_D2:X_D2 + 3] = value
        else:
            self._d2_start = value
            self._cfg = None

    @property
    def observer_state(self):
        """[ê, v̂_c] (body), None before the first sample."""
        return self._state.x[X_E:X_E + 6].copy() if self.started else None

    @property
    def q_ref(self):
        return self._state.q_ref.copy()

    @classmethod
    def from_scenario(cls, sc):
        """The controller a scenario's simulator runs (the law's nominal vehicle; the
        actuator limits when ``[actuators] saturation = true``)."""
        limits = {}
        if sc.realism.saturation:
            limits = dict(max_force_N=sc.vehicle.max_force_N,
                          max_torque_Nm=sc.vehicle.max_torque_Nm)
        ctl = cls(sc.gains, sc.law_vehicle, sc.array, sc.current_mode, sc.k_obs,
                  sc.current_estimate0_body, sc.free_direction0, sc.estimate_rate, **limits)
        ctl.set_stop_rule(sc.stop_radius, sc.stop_confirmations)
        return ctl

    def measurement_from_bearing_elevation(self, bearing_rad, elevation_rad, range_m,
                                           velocity_water_mps, angular_velocity_radps,
                                           attitude_quat, current_ned_mps=None):
        """``Measurement.from_bearing_elevation`` with this controller's array mount."""
        return Measurement.from_bearing_elevation(
            bearing_rad, elevation_rad, range_m, velocity_water_mps, angular_velocity_radps,
            attitude_quat, mount_position_m=self.usbl.mount, current_ned_mps=current_ned_mps)

    def _sample(self, m):
        """The fix of ``m`` (e of eq. 24, body, or None), its age, and the current in NED;
        checked here, before any compiled code sees them."""
        if not isinstance(m, Measurement):
            raise ParameterError("measurement", f"must be a Measurement, got "
                                                f"{type(m).__name__}")
        e = None
        if m.tdoa_s is not None:
            n_pairs = self.usbl.H_R.shape[0]
            if m.tdoa_s.shape != (n_pairs,):
                raise ParameterError("tdoa_s", f"must hold {n_pairs} TDOA for "
                                               f"{self.usbl.receivers.shape[0]} receivers, got "
                                               f"{m.tdoa_s.size}")
            e = estimate_position(m.tdoa_s, m.range_m, self.usbl)[0]
        elif m.position_body_m is not None:
            e = m.position_body_m.copy()
        elif not self.started:
            raise ParameterError("measurement", "the first sample (after construction or "
                                                "reset) must carry a USBL fix")
        zero = np.zeros(3)
        c = (zero, zero, zero)
        if self.current == "known":
            if m.current_ned_mps is None:
                raise ParameterError("current_ned_mps", "required when current = 'known'")
            c = tuple(zero if v is None else v for v in (
                m.current_ned_mps, m.current_rate_ned_mps2, m.current_accel_ned_mps3))
        return e, c

    def _check_start(self, state, e_used, used):
        """A given free direction must be at least checks.FREE_DIRECTION_MIN_ANGLE from the
        line of r1 = v_r^O / V_d at the first fix (R_e's first column, eqs. 6, 20; d(t0)
        without a current), the vector the construction uses, as the loader checks it;
        ``used``: the current the law used (after the guard)."""
        if not self.started and not isinstance(self.free_direction, str) \
                and self._d2_start is None:
            d = e_used / np.linalg.norm(e_used)
            Vd = self.gains.Vd
            r1 = reference_velocity(d, used, Vd)[0] / Vd
            _, refusal = free_direction(self.free_direction, r1, "free_direction")
            if refusal:
                raise ParameterError("free_direction", refusal.split(": ", 1)[1])

    def step(self, measurement, dt):
        """The command for this sample; then the internal state is advanced over ``dt`` (s,
        finite, > 0) as the command is held: d2 <- exp(S(ω_g) dt) d2, and the observer (25)
        by RK4, or, without a fix this sample, the prediction ê by dead reckoning: the
        simulator's own control step (``control_step.control_step``). A refused sample
        (ValueError) changes nothing. ``dt`` is checked as the loader checks a control period
        (``_check_dt``)."""
        dt = self._check_dt(dt)
        m = measurement
        e, c = self._sample(m)
        R = quat_to_rotmat(m.attitude_quat)
        st = _copy_state(self._state)  # committed only if the sample is accepted
        V2, _, fresh, flags, tau_law, v_c = control_step_arrays(
            st.x, st.q_ref, st.tau, st.z, st.aux, st.counters, st.law_state, dt,
            e is not None, np.zeros(3) if e is None else e, m.fix_age_s,
            m.velocity_water_mps, m.angular_velocity_radps, R, c[0], c[1], c[2],
            self._config())
        if not (np.all(np.isfinite(tau_law)) and np.all(np.isfinite(st.x))):
            raise ParameterError("measurement", "the law's output is not finite for this "
                                                "sample (inputs far outside their range?)")
        e_used = st.aux[A_E:A_E + 3].copy()
        self._check_start(st, e_used, st.aux[A_VC_USED:A_VC_USED + 3].copy())
        self._state = st
        if self._d2_start is not None:
            self._d2_start, self._cfg = None, None
        clipped = tuple(bool(f) for f in flags) if self.limits is not None else \
            (False, False, False, False)
        return Command(tau=st.tau.copy(), z=st.z.copy(), V2=float(V2),
                       position_body_m=e_used,
                       current_body_mps=st.aux[A_VC_USED:A_VC_USED + 3].copy(),
                       current_estimate_body_mps=v_c,
                       current_guarded=bool(st.aux[A_GUARDED] > 0.5), fix_used=bool(fresh),
                       clipped=clipped, tau_law=tau_law,
                       stop_count=int(st.counters[C_INSIDE]))

    def derivative(self, measurement):
        """Continuous-time form: (command, d/dt of [d2, ê, v̂_c]), the simulator's continuous
        evaluation (``control_step.continuous_rates``). Only the first call after
        construction or reset stores the initial state (d20, ê(0) = e(0), v̂_c(0))."""
        m = measurement
        e, c = self._sample(m)
        R = quat_to_rotmat(m.attitude_quat)
        st = _copy_state(self._state)
        tau, z, V2, guarded, v_c, e_used, dstate = continuous_arrays(
            st.x, st.q_ref, st.counters, e is not None, np.zeros(3) if e is None else e,
            m.fix_age_s, m.velocity_water_mps, m.angular_velocity_radps, R, c[0], c[1], c[2],
            self._config())
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(dstate))):
            raise ParameterError("measurement", "the law's output is not finite for this "
                                                "sample (inputs far outside their range?)")
        used = (guard_current(v_c, np.zeros(3), self.gains.Vd, self.gains.current_limit)[0]
                if guarded else np.array(v_c, dtype=float))  # as the law used it (27)
        self._check_start(st, e_used, used)
        self._state = st
        if self._d2_start is not None:
            self._d2_start, self._cfg = None, None
        cmd = Command(tau=tau, z=z, V2=float(V2), position_body_m=e_used,
                      current_body_mps=used, current_estimate_body_mps=np.array(v_c, float),
                      current_guarded=bool(guarded), fix_used=e is not None,
                      tau_law=tau.copy())
        return cmd, dstate


def _new_state(vc0):
    """A VehicleState before the first sample (control_step.py's layout)."""
    x = np.zeros(N_X)
    x[X_VC:X_VC + 3] = vc0
    aux = np.zeros(N_AUX)
    aux[A_RHO] = np.inf
    return VehicleState(x=x, q_ref=np.array([1.0, 0.0, 0.0, 0.0]), tau=np.zeros(4),
                        z=np.zeros(8), aux=aux, counters=np.zeros(N_COUNTERS, dtype=np.int64),
                        law_state=np.zeros(N_BASELINE_STATE))


def _copy_state(st):
    return VehicleState(*(a.copy() for a in st))


class CurrentObserver:
    """The GES current observer (25) on its own, for a user's loop: ``step(e, v_r, ω, dt)``
    (sampled, inputs held over dt) and ``derivative(e, v_r, ω)`` (continuous-time form).
    ``e`` is the target position in the body frame (eq. 24), ``v_r`` the DVL water-relative
    velocity, ``ω`` the gyro rate. State: [ê, v̂_c], initialised with ê(0) = e(0) and
    v̂_c(0) = ``current_estimate0`` (zero by default). Inputs are checked as in
    ``Measurement``."""

    def __init__(self, k_obs=10.0, current_estimate0=None):
        self.k_obs = _in_bounds("k_obs", _positive("k_obs", k_obs))
        self._vc0 = (np.zeros(3) if current_estimate0 is None
                     else _bounded("current_estimate0", current_estimate0, 3))
        self.state = None

    def reset(self):
        self.state = None

    @property
    def current_body(self):
        return None if self.state is None else self.state[3:6].copy()

    def _checked(self, e, v_r, omega):
        e = _bounded("e", e, 3)
        v_r = _bounded("v_r", v_r, 3)
        omega = _bounded("omega", omega, 3)
        state = self.state if self.state is not None else np.concatenate([e, self._vc0])
        return state, e, v_r, omega

    def derivative(self, e, v_r, omega):
        state, e, v_r, omega = self._checked(e, v_r, omega)
        self.state = state
        return observer_derivative(state, e, v_r, omega, self.k_obs)

    def step(self, e, v_r, omega, dt):

        dt = _in_bounds("dt", _positive("dt", dt))
        r = spectral_radius(sampled_observer_matrix(self.k_obs, dt))  # as the loader's check
        if r > 1.0 + TOL:  # the RK4 step of (25) over dt, a fix at each step
            raise ParameterError("dt", f"k_obs = {self.k_obs:g} 1/s stepped over dt = {dt:g} s "
                                       f"has a discrete error map of spectral radius {r:.4g} "
                                       "> 1 (unstable); use a shorter dt")
        state, e, v_r, omega = self._checked(e, v_r, omega)
        self.state = observer_step(state, e, v_r, omega, self.k_obs, dt)
        return self.current_body
