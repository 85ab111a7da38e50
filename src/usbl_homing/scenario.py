"""Scenarios: everything one run needs, read from a TOML file and validated into frozen
parameter objects. Every bad value is reported as ``ScenarioError`` naming the field (as
``section.key``) and the allowed range; nothing is silently changed.

Presets are TOML files shipped in ``usbl_homing/scenarios`` (scenarios) and
``usbl_homing/vehicles`` (vehicle data with their sources).
"""

import tomllib
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .baselines import LAWS, read_baseline
from .usbl import ARRAY_PRESETS, MEASUREMENT_MODELS, ReceiverArray
from .vehicle import ParameterError, Vehicle


class ScenarioError(ValueError):
    """A scenario that cannot be run: the message names the field and what is allowed."""


# ---------------------------------------------------------------- presets on disk

def _package_dir(name):
    return resources.files("usbl_homing") / name


def scenario_presets():
    """Names of the shipped scenario presets."""
    return sorted(p.name[:-5] for p in _package_dir("scenarios").iterdir()
                  if p.name.endswith(".toml"))


def vehicle_presets():
    return sorted(p.name[:-5] for p in _package_dir("vehicles").iterdir()
                  if p.name.endswith(".toml"))


def preset_text(name):
    """The TOML text of a scenario preset."""
    if name not in scenario_presets():
        raise ScenarioError(f"unknown scenario preset {name!r}; presets: "
                            f"{', '.join(scenario_presets())}")
    return (_package_dir("scenarios") / f"{name}.toml").read_text()


def _vehicle_file(name):
    if name not in vehicle_presets():
        raise ScenarioError(f"vehicle.preset: unknown vehicle {name!r}; allowed: "
                            f"{', '.join(vehicle_presets())}")
    return tomllib.loads((_package_dir("vehicles") / f"{name}.toml").read_text())


# ---------------------------------------------------------------- small typed readers

class _Section:
    """Reads the keys of one TOML table, remembering which were used to refuse the rest."""

    def __init__(self, data, name):
        if not isinstance(data, dict):
            raise ScenarioError(f"{name}: must be a table")
        self.data, self.name, self.used = data, name, set()

    def field(self, key):
        return f"{self.name}.{key}" if self.name else key

    def has(self, key):
        return key in self.data

    def raw(self, key, default=None):
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key, default=None, low=None, high=None, low_open=False, integer=False):
        val = self.raw(key, default)
        f = self.field(key)
        if val is None:
            raise ScenarioError(f"{f}: required")
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ScenarioError(f"{f}: must be a number, got {val!r}")
        if integer and (not float(val).is_integer()):
            raise ScenarioError(f"{f}: must be a whole number, got {val!r}")
        val = float(val)
        if not np.isfinite(val) and not (val == np.inf and high is None):
            raise ScenarioError(f"{f}: must be finite, got {val}")
        if low is not None and (val <= low if low_open else val < low):
            raise ScenarioError(f"{f}: must be {'>' if low_open else '>='} {low:g}, got {val:g}")
        if high is not None and val > high:
            raise ScenarioError(f"{f}: must be <= {high:g}, got {val:g}")
        return int(val) if integer else val

    def vector(self, key, n, default=None):
        val = self.raw(key, default)
        f = self.field(key)
        if val is None:
            raise ScenarioError(f"{f}: required ({n} numbers)")
        try:
            arr = np.array(val, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(f"{f}: must be a list of {n} numbers, got {val!r}") from None
        if arr.shape != (n,) or any(isinstance(x, bool) for x in val):
            raise ScenarioError(f"{f}: must be a list of {n} numbers, got {val!r}")
        if not np.all(np.isfinite(arr) | (arr == np.inf)):
            raise ScenarioError(f"{f}: must be finite numbers, got {val!r}")
        return arr

    def matrix3(self, key, default=None):
        """3 numbers (a diagonal) or a 3x3 nested list."""
        val = self.raw(key, default)
        f = self.field(key)
        try:
            arr = np.array(val, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape not in ((3,), (3, 3)) or not np.all(np.isfinite(arr)):
            raise ScenarioError(f"{f}: must be 3 numbers (a diagonal) or a 3x3 list, got {val!r}")
        return np.diag(arr) if arr.shape == (3,) else arr

    def choice(self, key, allowed, default=None):
        val = self.raw(key, default)
        if val not in allowed:
            raise ScenarioError(f"{self.field(key)}: must be one of "
                                f"{', '.join(repr(a) for a in allowed)}, got {val!r}")
        return val

    def boolean(self, key, default=False):
        val = self.raw(key, default)
        if not isinstance(val, bool):
            raise ScenarioError(f"{self.field(key)}: must be true or false, got {val!r}")
        return val

    def text(self, key, default=""):
        val = self.raw(key, default)
        if not isinstance(val, str):
            raise ScenarioError(f"{self.field(key)}: must be a string, got {val!r}")
        return val

    def sub(self, key):
        self.used.add(key)
        return _Section(self.data.get(key, {}), self.field(key))

    def finish(self):
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            where = self.name or "top level"
            raise ScenarioError(f"{self.field(unknown[0])}: unknown key in {where}; allowed: "
                                f"{', '.join(sorted(self.used))}")


def _positive_definite(field, A, symmetric=True):
    if symmetric and not np.allclose(A, A.T, rtol=1e-12, atol=0.0):
        raise ScenarioError(f"{field}: must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (A + A.T))
    if eig[0] <= 0.0:
        raise ScenarioError(f"{field}: must be positive definite "
                            f"(smallest eigenvalue {eig[0]:.6g} <= 0)")
    return A


# ---------------------------------------------------------------- currents

class CurrentWarning(UserWarning):
    """A time-varying current that leaves the region where the law is defined (V_d > |v_c|)."""


@dataclass(frozen=True)
class CurrentModel:
    """The ocean current in NED (Section V: constant; Remark 2: slowly time-varying).

    ``constant``: ``mean_ned``. ``gauss-markov``: ``mean_ned`` plus, on each axis, a first-order
    Gauss-Markov process x with time constant τ and stationary standard deviation σ, sampled
    every T and interpolated linearly: x_{k+1} = e^{-T/τ} x_k + σ sqrt(1 - e^{-2T/τ}) w_k,
    x_0 ~ N(0, σ²), w_k ~ N(0, 1), drawn from the run's seeded generator. ``series``: the
    user's samples (times_s, velocities_ned), interpolated linearly and held at the ends.
    """

    model: str = "constant"
    mean_ned: np.ndarray = None
    time_constant_s: float = 600.0
    sigma_mps: float = 0.0
    sample_period_s: float = 10.0
    times_s: np.ndarray = None
    velocities_ned: np.ndarray = None

    def table(self, t_max, rng=None):
        """Rows [t, v_n, v_e, v_d] for ``simulation.current_at``."""
        if self.model == "constant":
            return np.concatenate([[0.0], self.mean_ned])[None, :]
        if self.model == "series":
            return np.column_stack([self.times_s, self.velocities_ned])
        if rng is None:
            rng = np.random.default_rng(0)
        T = self.sample_period_s
        n = int(np.ceil(t_max / T)) + 2
        a = np.exp(-T / self.time_constant_s)
        b = self.sigma_mps * np.sqrt(1.0 - a * a)
        x = np.empty((n, 3))
        x[0] = self.sigma_mps * rng.standard_normal(3)
        for k in range(1, n):
            x[k] = a * x[k - 1] + b * rng.standard_normal(3)
        return np.column_stack([np.arange(n) * T, self.mean_ned + x])

    def speed_warning(self, Vd, table=None):
        """The text of a warning naming when |v_c(t)| >= V_d, or None."""
        tab = self.table(0.0) if table is None else table
        speed = np.linalg.norm(tab[:, 1:4], axis=1)
        bad = tab[speed >= Vd, 0]
        if bad.size == 0:
            return None
        shown = ", ".join(f"{t:g}" for t in bad[:8]) + (" ..." if bad.size > 8 else "")
        return (f"current: |v_c| = {speed.max():.3g} m/s reaches controller.desired_speed_mps "
                f"= {Vd:g} m/s (V_d > V_c, Appendix G) at t = {shown} s; the law then scales "
                "the current it uses back (controller.current_limit)")


def _read_current(sec):
    model = sec.choice("model", ("constant", "gauss-markov", "series"), default="constant")
    mean = sec.vector("velocity_ned_mps", 3, default=[0.0, 0.0, 0.0])
    if model == "constant":
        return CurrentModel(model=model, mean_ned=mean)
    if model == "gauss-markov":
        return CurrentModel(
            model=model, mean_ned=mean,
            time_constant_s=sec.number("time_constant_s", default=600.0, low=0.0, low_open=True),
            sigma_mps=sec.number("sigma_mps", default=0.1, low=0.0),
            sample_period_s=sec.number("sample_period_s", default=10.0, low=0.0, low_open=True))
    times = sec.raw("times_s")
    vels = sec.raw("velocities_ned_mps")
    try:
        times = np.array(times, dtype=float)
        vels = np.array(vels, dtype=float)
    except (TypeError, ValueError):
        times = vels = None
    if times is None or times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
        raise ScenarioError("current.times_s: must be a list of at least one time in seconds")
    if np.any(np.diff(times) <= 0):
        raise ScenarioError("current.times_s: must be strictly increasing")
    if vels is None or vels.shape != (times.size, 3) or not np.all(np.isfinite(vels)):
        raise ScenarioError(f"current.velocities_ned_mps: must be {times.size} rows of "
                            "[v_n, v_e, v_d] (one per current.times_s)")
    return CurrentModel(model=model, mean_ned=vels[0], times_s=times, velocities_ned=vels)


# ---------------------------------------------------------------- the scenario

@dataclass(frozen=True)
class Gains:
    """Gains of (11)-(13): k1 (1/s), K2 (symmetric PD, 1/s), K3 (PD, 1/s), V_d (m/s)."""

    k1: float
    K2: np.ndarray
    K3: np.ndarray
    desired_speed: float
    current_limit: float = 0.9


@dataclass(frozen=True)
class Realism:
    """Sensor noise, the acoustic link, actuators and parameter uncertainty (SI units,
    radians). Defaults: the paper's ideal sensors, one fix per control period."""

    dvl_sigma: float = 0.0  # m/s, DVL water-relative velocity
    roll_pitch_sigma: float = 0.0  # rad
    yaw_sigma: float = 0.0  # rad
    gyro_sigma: float = 0.0  # rad/s
    use_accel: bool = False  # Remark 3: measured v̇ in ω̇_d instead of the model
    accel_sigma: float = 0.0  # m/s²
    range_time_sigma: float = 0.0  # s, USBL common mode (range)
    toa_sigma: float = 0.0  # s, USBL differential mode (each receiver's time of arrival)
    ping_period: float = None  # s; None: every control period
    latency: bool = False
    dropout_probability: float = 0.0
    dropout_per_km: float = 0.0
    outlier_probability: float = 0.0
    outlier_magnitude: float = 10.0  # m
    gate: str = "none"
    gate_sigmas: float = 4.0
    gate_floor: float = 1.0  # m
    gate_max_rejections: int = 5
    sound_speed_error: float = 0.0  # m/s, true minus assumed
    misalignment: np.ndarray = None  # rad, [roll, pitch, yaw] of the array in the body
    saturation: bool = False
    uncertainty: float = 0.0  # ± fraction, uniform
    fixed_factors: dict = None  # name -> factors, when the perturbation is given

    @property
    def needs_sampled(self):
        return [name for name, on in (
            ("sensors.dvl_sigma_mps", self.dvl_sigma > 0),
            ("sensors.roll_pitch_sigma_deg", self.roll_pitch_sigma > 0),
            ("sensors.yaw_sigma_deg", self.yaw_sigma > 0),
            ("sensors.gyro_sigma_degps", self.gyro_sigma > 0),
            ("sensors.accelerometer", self.use_accel),
            ("usbl.range_time_sigma_s", self.range_time_sigma > 0),
            ("usbl.toa_sigma_s", self.toa_sigma > 0),
            ("usbl.ping_period_s", self.ping_period is not None),
            ("usbl.acoustic_latency", self.latency),
            ("usbl.dropout_probability", self.dropout_probability > 0),
            ("usbl.dropout_per_km", self.dropout_per_km > 0),
            ("usbl.outlier_probability", self.outlier_probability > 0),
            ("usbl.gate", self.gate != "none"),
        ) if on]


def _read_realism(top, control_period):
    se = top.sub("sensors")
    kw = dict(
        dvl_sigma=se.number("dvl_sigma_mps", default=0.0, low=0.0),
        roll_pitch_sigma=np.deg2rad(se.number("roll_pitch_sigma_deg", default=0.0, low=0.0)),
        yaw_sigma=np.deg2rad(se.number("yaw_sigma_deg", default=0.0, low=0.0)),
        gyro_sigma=np.deg2rad(se.number("gyro_sigma_degps", default=0.0, low=0.0)),
        use_accel=se.boolean("accelerometer", default=False),
        accel_sigma=se.number("accel_sigma_mps2", default=0.0, low=0.0),
    )
    se.finish()
    us = top.sub("usbl")
    ping = us.raw("ping_period_s", "control")
    if ping == "control":
        ping = None
    else:
        ping = us.number("ping_period_s", low=0.0, low_open=True)
        ratio = ping / control_period
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ScenarioError(f"usbl.ping_period_s: must be \"control\" or a whole multiple "
                                f"(>= 1) of simulation.control_period_s = {control_period:g} s, "
                                f"got {ping:g} s")
    kw.update(
        range_time_sigma=us.number("range_time_sigma_s", default=0.0, low=0.0),
        toa_sigma=us.number("toa_sigma_s", default=0.0, low=0.0),
        ping_period=ping,
        latency=us.boolean("acoustic_latency", default=False),
        dropout_probability=us.number("dropout_probability", default=0.0, low=0.0, high=1.0),
        dropout_per_km=us.number("dropout_per_km", default=0.0, low=0.0),
        outlier_probability=us.number("outlier_probability", default=0.0, low=0.0, high=1.0),
        outlier_magnitude=us.number("outlier_magnitude_m", default=10.0, low=0.0),
        gate=us.choice("gate", ("none", "innovation"), default="none"),
        gate_sigmas=us.number("gate_sigmas", default=4.0, low=0.0, low_open=True),
        gate_floor=us.number("gate_floor_m", default=1.0, low=0.0, low_open=True),
        gate_max_rejections=us.number("gate_max_rejections", default=5, low=0, integer=True),
        sound_speed_error=us.number("sound_speed_error_mps", default=0.0, low=-500.0,
                                    high=500.0),
        misalignment=np.deg2rad(us.vector("misalignment_deg", 3, default=[0.0, 0.0, 0.0])),
    )
    us.finish()
    ac = top.sub("actuators")
    kw["saturation"] = ac.boolean("saturation", default=False)
    ac.finish()
    un = top.sub("uncertainty")
    kw["uncertainty"] = un.number("fraction", default=0.0, low=0.0, high=0.9)
    fixed = {}
    for key, n in (("mass_factors", 3), ("inertia_factors", 3), ("linear_damping_factors", 6),
                   ("quadratic_damping_factors", 6)):
        if un.has(key):
            f = un.vector(key, n)
            if np.any(f <= 0):
                raise ScenarioError(f"uncertainty.{key}: must be {n} numbers > 0")
            fixed[key] = f
    if fixed and len(fixed) != 4:
        missing = sorted({"mass_factors", "inertia_factors", "linear_damping_factors",
                          "quadratic_damping_factors"} - set(fixed))
        raise ScenarioError(f"uncertainty.{missing[0]}: required when any factor is fixed "
                            "(give all four lists, or none and a fraction)")
    if fixed and kw["uncertainty"] > 0:
        raise ScenarioError("uncertainty.fraction: give either a fraction (drawn per run) or "
                            "fixed factors, not both")
    kw["fixed_factors"] = fixed or None
    un.finish()
    return Realism(**kw)


# ---------------------------------------------------------------- what a campaign draws

RANDOM_KEYS = {  # name -> size; drawn in this order, from the run's generator, first of all
    "initial_position_ned_m": 3,
    "initial_euler_deg": 3,
    "initial_velocity_body_mps": 3,
    "initial_angular_velocity_body_radps": 3,
    "target_position_ned_m": 3,
    "current_speed_mps": 1,
    "current_direction_deg": 1,  # horizontal, clockwise from north
}


@dataclass(frozen=True, eq=False)
class Distribution:
    """``uniform`` on [low, high] or ``normal`` (mean, std), elementwise."""

    kind: str
    a: np.ndarray
    b: np.ndarray

    def draw(self, rng):
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b)
        return rng.normal(self.a, self.b)


def _read_random(sec, Vd, current):
    out = {}
    for key in list(sec.data):
        if key not in RANDOM_KEYS:
            raise ScenarioError(f"random.{key}: unknown key; allowed: {', '.join(RANDOM_KEYS)}")
    for key, n in RANDOM_KEYS.items():
        if not sec.has(key):
            continue
        spec = sec.raw(key)
        field = f"random.{key}"
        if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in (
                "uniform", "normal"):
            raise ScenarioError(f"{field}: must be {{ uniform = [low, high] }} or "
                                "{ normal = [mean, std] }")
        kind, val = next(iter(spec.items()))
        try:
            pair = np.array(val, dtype=float)
        except (TypeError, ValueError):
            pair = None
        shape = (2,) if n == 1 else (2, n)
        if pair is None or pair.shape != shape or not np.all(np.isfinite(pair)):
            what = "2 numbers" if n == 1 else f"2 lists of {n} numbers"
            raise ScenarioError(f"{field}: {kind} needs {what}, got {val!r}")
        a, b = pair[0], pair[1]
        if kind == "uniform" and np.any(b < a):
            raise ScenarioError(f"{field}: uniform needs low <= high, got {val!r}")
        if kind == "normal" and np.any(b < 0):
            raise ScenarioError(f"{field}: normal needs std >= 0, got {val!r}")
        out[key] = Distribution(kind, a, b)
    if "current_speed_mps" in out:
        dist = out["current_speed_mps"]
        if dist.kind != "uniform" or dist.a < 0 or dist.b >= Vd:
            raise ScenarioError(
                f"random.current_speed_mps: must be uniform on [low, high] with 0 <= low and "
                f"high < controller.desired_speed_mps = {Vd:g} m/s (V_d > V_c, Appendix G)")
    if ("current_speed_mps" in out or "current_direction_deg" in out) and \
            current.model != "constant":
        raise ScenarioError("random.current_speed_mps: a drawn current needs current.model = "
                            "\"constant\"")
    return out


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    vehicle: Vehicle  # what the plant is
    law_vehicle: Vehicle  # what the law believes (nominal)
    array: ReceiverArray
    gains: Gains
    target_ned: np.ndarray
    position0_ned: np.ndarray
    euler0: np.ndarray  # rad
    velocity0_body: np.ndarray  # relative to the water, m/s
    rate0_body: np.ndarray  # rad/s
    free_direction0: object  # "level", "minimal-rotation" or a body-frame vector (d20)
    current_ned: np.ndarray  # the constant (or mean) current, NED, m/s
    current: "CurrentModel"
    current_mode: str
    k_obs: float
    current_estimate0_body: np.ndarray
    mode: str
    dt: float
    control_period: float
    t_max: float
    stop_radius: float
    r_min: float
    log_every: int
    realism: Realism
    random: dict  # name -> Distribution, what each run of a campaign draws
    source: dict  # the parsed TOML, as the user wrote it
    law: str = "batista2009"  # controller.law: baselines.LAWS
    baseline: object = None  # baselines.BaselineGains (used by the baseline laws)

    @property
    def control_steps(self):
        return int(round(self.control_period / self.dt))


_VEHICLE_KEYS = ("mass_matrix_kg", "inertia_kgm2", "linear_damping", "quadratic_damping",
                 "weight_N", "buoyancy_N", "center_of_buoyancy_m")
_ACTUATOR_KEYS = ("max_force_N", "max_torque_Nm")


def _read_vehicle(sec):
    preset = sec.raw("preset")
    base = {}
    name = "custom"
    source = ""
    if preset is not None:
        data = _vehicle_file(preset)
        base.update(data.get("model", {}))
        base.update({k: v for k, v in data.get("actuators", {}).items() if k in _ACTUATOR_KEYS})
        name = data.get("name", preset)
        source = data.get("source", {}).get("citation", "")
    for key in _VEHICLE_KEYS + _ACTUATOR_KEYS:
        if sec.has(key):
            base[key] = sec.raw(key)
    sec.raw("mass_kg")  # informational, allowed
    merged = _Section(base, sec.name)
    for key in _VEHICLE_KEYS:
        if key not in base:
            raise ScenarioError(f"{sec.field(key)}: required (no vehicle.preset gives it)")
    try:
        return Vehicle(
            name=name,
            M=merged.matrix3("mass_matrix_kg"), J=merged.matrix3("inertia_kgm2"),
            linear_damping=merged.vector("linear_damping", 6),
            quadratic_damping=merged.vector("quadratic_damping", 6),
            weight_N=merged.number("weight_N", low=0.0),
            buoyancy_N=merged.number("buoyancy_N", low=0.0),
            r_B=merged.vector("center_of_buoyancy_m", 3),
            max_force_N=merged.number("max_force_N", default=np.inf, low=0.0, low_open=True),
            max_torque_Nm=merged.vector("max_torque_Nm", 3, default=[np.inf] * 3),
            source=source,
        )
    except ParameterError as exc:
        raise ScenarioError(f"{sec.name}.{exc}") from None


def _read_array(sec):
    preset = sec.raw("preset")
    if preset is not None and sec.has("receivers_m"):
        raise ScenarioError(f"{sec.field('receivers_m')}: give either array.preset or "
                            "array.receivers_m, not both")
    if preset is not None:
        if preset not in ARRAY_PRESETS:
            raise ScenarioError(f"{sec.field('preset')}: must be one of "
                                f"{', '.join(sorted(ARRAY_PRESETS))}, got {preset!r}")
        radius = sec.number("radius_m", default=0.1, low=0.0, low_open=True)
        receivers = ARRAY_PRESETS[preset](radius)
    else:
        val = sec.raw("receivers_m")
        try:
            receivers = np.array(val, dtype=float)
        except (TypeError, ValueError):
            receivers = None
        if receivers is None or receivers.ndim != 2 or receivers.shape[1] != 3:
            raise ScenarioError(f"{sec.field('receivers_m')}: give array.preset (one of "
                                f"{', '.join(sorted(ARRAY_PRESETS))}) or a list of [x, y, z] "
                                "receiver positions in metres")
    try:
        return ReceiverArray(
            receivers_m=receivers,
            mount_m=sec.vector("mount_position_m", 3, default=[0.0, 0.0, 0.0]),
            sound_speed_mps=sec.number("sound_speed_mps", default=1500.0, low=0.0,
                                       low_open=True),
            measurement_model=sec.choice("measurement_model", tuple(MEASUREMENT_MODELS),
                                         default="plane-wave"),
        )
    except ParameterError as exc:
        raise ScenarioError(str(exc)) from None


def load_scenario(source, name=None):
    """Load a scenario from a preset name, a path to a TOML file, or a parsed dict."""
    if isinstance(source, dict):
        data = source
    else:
        text = None
        path = Path(str(source))
        if isinstance(source, str) and source in scenario_presets() and not path.exists():
            text = preset_text(source)
            name = name or source
        else:
            if not path.is_file():
                raise ScenarioError(f"{source}: no such scenario file or preset (presets: "
                                    f"{', '.join(scenario_presets())})")
            text = path.read_text()
            name = name or path.stem
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    return _build(data, name)


_TOP_KEYS = ("name", "description", "vehicle", "array", "target", "initial", "current",
             "controller", "observer", "simulation", "sensors", "usbl", "actuators",
             "uncertainty", "random", "baseline")


def _build(data, default_name):
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown key at top level; allowed: "
                            f"{', '.join(_TOP_KEYS)}")
    top = _Section(data, "")
    name = top.text("name", default_name or "scenario")
    description = top.text("description", "")

    vs = top.sub("vehicle")
    vehicle = _read_vehicle(vs)
    vs.finish()
    array_sec = top.sub("array")
    array = _read_array(array_sec)
    array_sec.finish()

    tg = top.sub("target")
    target = tg.vector("position_ned_m", 3)
    tg.finish()

    ini = top.sub("initial")
    p0 = ini.vector("position_ned_m", 3)
    euler0 = np.deg2rad(ini.vector("euler_deg", 3, default=[0.0, 0.0, 0.0]))
    v0 = ini.vector("velocity_body_mps", 3, default=[0.0, 0.0, 0.0])
    w0 = ini.vector("angular_velocity_body_radps", 3, default=[0.0, 0.0, 0.0])
    d20 = ini.raw("free_direction_body", "level")
    if d20 not in ("level", "minimal-rotation"):
        if isinstance(d20, str):
            raise ScenarioError(f"initial.free_direction_body: must be \"level\", "
                                f"\"minimal-rotation\" or a vector [x, y, z], got {d20!r}")
        d20 = ini.vector("free_direction_body", 3)
        if np.linalg.norm(d20) == 0.0:
            raise ScenarioError("initial.free_direction_body: must be a nonzero vector")
    ini.finish()
    if np.linalg.norm(target - p0) == 0.0:
        raise ScenarioError("initial.position_ned_m: must differ from target.position_ned_m")

    cur = top.sub("current")
    current = _read_current(cur)
    cur.finish()
    current_ned = current.mean_ned

    ctl = top.sub("controller")
    Vd = ctl.number("desired_speed_mps", low=0.0, low_open=True)
    k1 = ctl.number("k1", low=0.0, low_open=True)
    K2 = _positive_definite("controller.K2", ctl.matrix3("K2"))
    K3 = _positive_definite("controller.K3", ctl.matrix3("K3"), symmetric=False)
    current_mode = ctl.choice("current", ("none", "known", "observer"), default="none")
    current_limit = ctl.number("current_limit", default=0.9, low=0.0, low_open=True, high=0.999)
    law = ctl.choice("law", tuple(LAWS), default="batista2009")
    ctl.finish()
    gains = Gains(k1=k1, K2=K2, K3=K3, desired_speed=Vd, current_limit=current_limit)

    speed_c = float(np.linalg.norm(current_ned))
    if current.model == "series":
        speed_c = float(np.max(np.linalg.norm(current.velocities_ned, axis=1)))
        if speed_c >= Vd:
            warnings.warn(current.speed_warning(Vd), CurrentWarning, stacklevel=3)
    elif speed_c >= Vd:
        raise ScenarioError(
            f"current.velocity_ned_mps: the current speed |v_c| = {speed_c:g} m/s must be below "
            f"controller.desired_speed_mps = {Vd:g} m/s (V_d > V_c, Appendix G)")

    obs = top.sub("observer")
    k_obs = obs.number("k_obs", default=10.0, low=0.0, low_open=True)
    vc_hat0 = obs.vector("initial_current_body_mps", 3, default=[0.0, 0.0, 0.0])
    obs.finish()

    sim = top.sub("simulation")
    mode = sim.choice("mode", ("continuous", "sampled"), default="continuous")
    dt = sim.number("dt_s", default=0.01, low=0.0, low_open=True, high=1.0)
    control_period = sim.number("control_period_s", default=dt, low=0.0, low_open=True)
    ratio = control_period / dt
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ScenarioError(f"simulation.control_period_s: must be a whole multiple (>= 1) of "
                            f"simulation.dt_s = {dt:g} s, got {control_period:g} s")
    t_max = sim.number("t_max_s", default=2000.0, low=0.0, low_open=True)
    log_every = sim.number("log_every", default=10, low=1, integer=True)
    with_current = speed_c > 0.0 or current.model != "constant" or current_mode != "none"
    r_min = vehicle.r_min(Vd, with_current=with_current)
    condition = "(23)" if with_current else "(14)"
    stop_raw = sim.raw("stop_radius_m", "r_min")
    if stop_raw == "r_min":
        stop_radius = r_min
    elif isinstance(stop_raw, (int, float)) and not isinstance(stop_raw, bool):
        stop_radius = sim.number("stop_radius_m", low=0.0, low_open=True)
    else:
        raise ScenarioError(f"simulation.stop_radius_m: must be \"r_min\" or a number of metres, "
                            f"got {stop_raw!r}")
    allow_inside = sim.boolean("allow_inside_r_min", default=False)
    sim.finish()
    baseline = read_baseline(top, law, mode, vehicle, Vd, control_period, ScenarioError)
    realism = _read_realism(top, control_period)
    if mode == "continuous" and realism.needs_sampled:
        raise ScenarioError(f"{realism.needs_sampled[0]}: sensor noise and the acoustic link "
                            "need simulation.mode = \"sampled\" (the continuous mode is the "
                            "paper's ideal, noise-free loop)")
    if realism.saturation and not (np.isfinite(vehicle.max_force_N)
                                   and np.all(np.isfinite(vehicle.max_torque_Nm))):
        raise ScenarioError("actuators.saturation: the vehicle has no finite max_force_N / "
                            "max_torque_Nm; give them in [vehicle]")
    if stop_radius < r_min and not allow_inside:
        raise ScenarioError(
            f"simulation.stop_radius_m: {stop_radius:g} m is inside R_min = {r_min:.6g} m of "
            f"condition {condition} for this vehicle and V_d, where the theorems do not hold; "
            "use a larger radius, or set simulation.allow_inside_r_min = true to accept it")
    rnd = top.sub("random")
    random_spec = _read_random(rnd, Vd, current)
    for key in ("description",):
        top.used.add(key)
    top.finish()

    return Scenario(
        name=name, description=description, vehicle=vehicle, law_vehicle=vehicle, array=array,
        gains=gains, target_ned=target, position0_ned=p0, euler0=euler0, velocity0_body=v0,
        rate0_body=w0, free_direction0=d20, current_ned=current_ned, current=current,
        current_mode=current_mode,
        k_obs=k_obs, current_estimate0_body=vc_hat0, mode=mode, dt=dt,
        control_period=control_period, t_max=t_max, stop_radius=stop_radius, r_min=r_min,
        log_every=log_every, realism=realism, random=random_spec, source=data, law=law,
        baseline=baseline,
    )
