"""Scenarios: everything one run needs, read from a TOML file and validated into frozen
parameter objects. Every bad value is reported as ``ScenarioError`` naming the field (as
``section.key``) and the allowed range; nothing is silently changed.

Presets are TOML files shipped in ``usbl_homing/scenarios`` (scenarios) and
``usbl_homing/vehicles`` (vehicle data with their sources).
"""

import dataclasses
import json
import tomllib
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .core.errors import ScenarioError  # noqa: F401 (public: usbl_homing.scenario.ScenarioError)
from .model.current import current_pieces
from .model.plant_full import PlantSpec, full_model_from_table, preset_full_model
from .control.baselines import BASELINE_KEYS, LAWS, read_baseline
from .model.usbl import ARRAY_PRESETS, MEASUREMENT_MODELS, ReceiverArray
from .model.vehicle import ParameterError, Vehicle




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
        raise ScenarioError(f"unknown scenario preset {_short_repr(name)}; presets: "
                            f"{', '.join(scenario_presets())}")
    return (_package_dir("scenarios") / f"{name}.toml").read_text()


def vehicle_text(name):
    """The TOML text of a vehicle preset."""
    if name not in vehicle_presets():
        raise ScenarioError(f"vehicle.preset: unknown vehicle {_short_repr(name)}; allowed: "
                            f"{', '.join(vehicle_presets())}")
    return (_package_dir("vehicles") / f"{name}.toml").read_text()


VEHICLE_FILE_TABLES = ("source", "model", "actuators", "full")  # full: plant_full.py


def _vehicle_file(name, path=None):
    """A vehicle description: a preset by name, or a file of the same format (``path``):
    top-level name, description, length_m, mass_kg (informational, shown by `usbl-homing
    vehicles`), [source], [model] (the keys of [vehicle]), [actuators]."""
    if path is None:
        return _vehicle_tables(parse_toml(vehicle_text(name), f"vehicle preset {name!r}"),
                               f"vehicle preset {name!r}")
    label = f"vehicle.file: {path}"
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(f"{label} is a directory, not a vehicle file (give the path of a "
                            "TOML file, relative to the scenario file)")
    if p.exists() and not p.is_file():
        raise ScenarioError(f"{label} is not a regular file (a device, a pipe or a socket); "
                            "give the path of a TOML vehicle file")
    if not p.is_file():
        raise ScenarioError(f"vehicle.file: no such file {str(path)!r}")
    return _vehicle_tables(parse_toml(_read_text(p, label), label), label)


def _vehicle_tables(data, label):
    """A vehicle file's top-level shape: its tables are tables, its texts texts."""
    for key in VEHICLE_FILE_TABLES:
        if key in data and not isinstance(data[key], dict):
            raise ScenarioError(f"{label}: {key} must be a table ([{key}]), got "
                                f"{_short_repr(data[key])}")
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(f"{label}: {key} must be a string, got "
                                f"{_short_repr(data[key])}")
    citation = data.get("source", {}).get("citation", "")
    if not isinstance(citation, str):
        raise ScenarioError(f"{label}: source.citation must be a string, got "
                            f"{_short_repr(citation)}")
    return data


# TOML 1.0: an integer that does not fit in 64 bits must be an error (tomllib accepts it).
INT64 = 2 ** 63
MAX_NESTING = 32  # tables and arrays within each other; a scenario needs 4


def parse_toml(text, label):
    """TOML text parsed, or a one-line ScenarioError starting with ``label``: a syntax
    error, nesting too deep for the parser (no RecursionError), an integer beyond TOML's
    64-bit range (named by its key)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{label}: arrays or tables nested too deeply to read (at most "
                            f"{MAX_NESTING} levels; a scenario needs 4)") from None
    except ValueError:  # Python's int() refuses a literal of more than 4300 digits
        raise ScenarioError(f"{label}: an integer of thousands of digits, beyond TOML's "
                            "64-bit integer range (|n| < 2^63) and every allowed value") \
            from None
    check_tree(data, label)
    return data


def check_tree(data, label=""):
    """Walk parsed TOML (or a dict given in Python) without recursion: at most MAX_NESTING
    levels, and every integer within 64 bits, each refused naming its key."""
    stack = [(data, "", 0)]
    where_file = f" (in {label})" if label else ""
    while stack:
        node, where, depth = stack.pop()
        if depth > MAX_NESTING:
            raise ScenarioError(f"{where}: nested more than {MAX_NESTING} levels deep (a "
                                f"scenario needs 4){where_file}")
        if isinstance(node, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k), depth + 1)
                         for k, v in node.items())
        elif isinstance(node, (list, tuple)):
            stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(node))
        elif isinstance(node, int) and not isinstance(node, bool) and not (
                -INT64 <= node < INT64):
            raise ScenarioError(f"{where}: an integer of {_digits(node)} digits, beyond "
                                "TOML's 64-bit integer range (|n| < 2^63) and every allowed "
                                f"value; write the number you mean{where_file}")


# ---------------------------------------------------------------- the field table

REQUIRED = object()  # a Field default: the key must be given (by the file or a preset)


@dataclass(frozen=True)
class Field:
    """One scenario key, declared once: what it holds, its unit and allowed range, its
    default, the modes that use it and its doc line. The loader reads every key through its
    Field, so every key gets the same checks (type, shape, finiteness, range), and the
    reference page docs/scenario-reference.md is made from this table.

    ``kind``: number, integer, vector (``n`` numbers), matrix3 (3 numbers = a diagonal, or
    3x3), choice (``choices``), bool, text, or special (read by its own code, which still
    takes ``low``/``high`` from here). Numbers must be finite unless ``allow_inf`` (then
    +inf means unlimited). ``modes``: the simulation modes that use the key; in the other
    mode a key given is refused, never ignored."""

    key: str
    kind: str
    default: object = REQUIRED
    low: float = None
    high: float = None
    low_open: bool = False
    n: int = None
    choices: tuple = None
    allow_inf: bool = False
    unit: str = ""
    modes: tuple = ("continuous", "sampled")
    doc: str = ""


SAMPLED = ("sampled",)
SQRT2 = 2.0 ** 0.5
# [usbl] datasheet keys: key -> (the key it replaces, what converts it, as text)
DATASHEET_KEYS = {"range_sigma_m": ("range_time_sigma_s", "/ array.sound_speed_mps"),
                  "tdoa_sigma_s": ("toa_sigma_s", "/ √2")}
_F = Field
FIELDS = [
    _F("name", "text", "", doc="the scenario's name (default: the file name)"),
    _F("description", "text", "", doc="one line shown by `usbl-homing scenarios`"),
    # vehicle: a preset and/or the parameters of model (2)
    _F("vehicle.preset", "special", None, doc="a vehicle preset (`usbl-homing vehicles`)"),
    _F("vehicle.file", "special", None,
       doc="a vehicle file in the presets' format (`usbl-homing show remus100` prints one), "
           "relative to the scenario file"),
    _F("vehicle.mass_matrix_kg", "matrix3", low=-1e9, high=1e9, unit="kg",
       doc="M of (2), added mass included, symmetric positive definite (off-diagonal terms "
           "of either sign; or give rigid_body_mass_kg and added_mass_kg)"),
    _F("vehicle.rigid_body_mass_kg", "matrix3", None, low=0.0, high=1e9, unit="kg",
       doc="M_RB: the mass (3 numbers m, m, m, or 3x3); M = M_RB + M_A"),
    _F("vehicle.added_mass_kg", "matrix3", None, low=-1e9, high=1e9, unit="kg",
       doc="M_A = -diag(X_udot, Y_vdot, Z_wdot) (positive for a hull), or 3x3"),
    _F("vehicle.inertia_kgm2", "matrix3", low=-1e9, high=1e9, unit="kg m^2",
       doc="J of (2), added inertia included, symmetric positive definite (products of "
           "inertia of either sign; or rigid_body_inertia_kgm2 + added_inertia_kgm2)"),
    _F("vehicle.rigid_body_inertia_kgm2", "matrix3", None, low=-1e9, high=1e9, unit="kg m^2",
       doc="I_RB about the body origin"),
    _F("vehicle.added_inertia_kgm2", "matrix3", None, low=-1e9, high=1e9, unit="kg m^2",
       doc="J_A = -diag(K_pdot, M_qdot, N_rdot), or 3x3"),
    _F("vehicle.linear_damping", "vector", n=6, low=0.0, high=1e9,
       unit="N s/m, N m s/rad", doc="[X_u, Y_v, Z_w, K_p, M_q, N_r] as magnitudes (>= 0)"),
    _F("vehicle.quadratic_damping", "vector", n=6, low=0.0, high=1e9,
       unit="N s^2/m^2, N m s^2/rad^2", doc="[X_|u|u, ..., N_|r|r] as magnitudes"),
    _F("vehicle.weight_N", "number", low=0.0, high=1e10, unit="N", doc="W"),
    _F("vehicle.buoyancy_N", "number", low=0.0, high=1e10, unit="N",
       doc="B (a warning names the net force when it differs from W)"),
    _F("vehicle.ballast", "choice", "as-given", choices=("as-given", "neutral"),
       doc="\"neutral\": B is set equal to W (the paper's assumption)"),
    _F("vehicle.center_of_buoyancy_m", "vector", n=3, low=-100.0, high=100.0, unit="m",
       doc="r_B relative to the centre of mass, body axes, z down"),
    _F("vehicle.max_force_N", "number", float("inf"), low=0.0, low_open=True, high=1e9,
       allow_inf=True, unit="N", doc="surge force limit (inf: none)"),
    _F("vehicle.max_torque_Nm", "vector", [float("inf")] * 3, n=3, low=0.0, low_open=True,
       high=1e9, allow_inf=True, unit="N m", doc="[τ_p, τ_q, τ_r] limits"),
    _F("vehicle.full", "special", None,
       doc="plant.model = \"full\": the full model's tables (as a vehicle file's [full]); "
           "replaces the preset's"),
    # array
    _F("array.preset", "choice", None, choices=tuple(sorted(ARRAY_PRESETS)),
       doc="receiver geometry preset (or receivers_m)"),
    _F("array.radius_m", "number", 0.1, low=1e-3, high=10.0, unit="m",
       doc="radius of a preset array"),
    _F("array.receivers_m", "special", None, low=-10.0, high=10.0, unit="m",
       doc="[[x, y, z], ...]: >= 4 receivers, not coplanar, about the acoustic centre"),
    _F("array.mount_position_m", "vector", [0.0, 0.0, 0.0], n=3, low=-100.0, high=100.0,
       unit="m", doc="the array centre in the body frame (a lever arm)"),
    _F("array.sound_speed_mps", "number", 1500.0, low=100.0, high=10000.0, unit="m/s",
       doc="the sound speed the estimator assumes"),
    _F("array.measurement_model", "choice", "plane-wave", choices=tuple(MEASUREMENT_MODELS),
       doc="TDOA from eq. (3), or each time of arrival from the exact geometry"),
    # geometry of the run
    _F("target.position_ned_m", "vector", n=3, low=-1e7, high=1e7, unit="m",
       doc="the transponder, NED"),
    _F("initial.position_ned_m", "vector", n=3, low=-1e7, high=1e7, unit="m",
       doc="the start, NED"),
    _F("initial.euler_deg", "vector", [0.0, 0.0, 0.0], n=3, low=-720.0, high=720.0,
       unit="deg", doc="[roll, pitch, yaw], ZYX"),
    _F("initial.velocity_body_mps", "vector", [0.0, 0.0, 0.0], n=3, low=-50.0, high=50.0,
       unit="m/s", doc="v_r(0), relative to the water"),
    _F("initial.angular_velocity_body_radps", "vector", [0.0, 0.0, 0.0], n=3, low=-20.0,
       high=20.0, unit="rad/s", doc="ω(0)"),
    _F("initial.free_direction_body", "special", "level", low=-1e3, high=1e3,
       doc="d20: \"level\", \"minimal-rotation\" or a body vector [x, y, z]"),
    # current
    _F("current.model", "choice", "constant", choices=("constant", "gauss-markov", "series"),
       doc="constant (Section V), Gauss-Markov or your samples (Remark 2)"),
    _F("current.velocity_ned_mps", "vector", [0.0, 0.0, 0.0], n=3, low=-20.0, high=20.0,
       unit="m/s", doc="the current (or its mean), NED, the direction the water flows toward"),
    _F("current.time_constant_s", "number", 600.0, low=0.0, low_open=True, high=1e7,
       unit="s", doc="gauss-markov: τ"),
    _F("current.sigma_mps", "number", 0.1, low=0.0, high=10.0, unit="m/s",
       doc="gauss-markov: stationary std per axis"),
    _F("current.sample_period_s", "number", 10.0, low=1e-3, high=1e6, unit="s",
       doc="gauss-markov: sample period (at most 1e6 samples per run)"),
    _F("current.interpolation", "choice", "linear", choices=("linear", "cubic"),
       doc="series, gauss-markov: linear, or a C² (clamped) cubic spline, with which the "
           "known-current law follows Appendix E exactly (docs/theory-currents.md)"),
    _F("current.times_s", "special", None, low=-1e9, high=1e9, unit="s",
       doc="series: strictly increasing sample times"),
    _F("current.velocities_ned_mps", "special", None, low=-20.0, high=20.0, unit="m/s",
       doc="series: one [v_n, v_e, v_d] per time"),
    # controller and observer
    _F("controller.desired_speed_mps", "number", low=1e-3, high=50.0, unit="m/s",
       doc="V_d > 0 (and > |v_c|, Appendix G)"),
    _F("controller.k1", "number", low=0.0, low_open=True, high=1e4, unit="1/s",
       doc="k1 of (11)"),
    _F("controller.K2", "matrix3", low=-1e6, high=1e6, unit="1/s",
       doc="K2 of (12): symmetric positive definite"),
    _F("controller.K3", "matrix3", low=-1e6, high=1e6, unit="1/s",
       doc="K3 of (13): positive definite"),
    _F("controller.current", "choice", "none", choices=("none", "known", "observer"),
       doc="what the law is told of the current"),
    _F("controller.current_limit", "number", 0.9, low=0.0, low_open=True, high=0.999,
       doc="the estimate guard: |v̂_c| is kept <= this times V_d"),
    _F("controller.law", "choice", "batista2009", choices=tuple(LAWS),
       doc="the paper's law, or a baseline (sampled mode only; docs/comparison.md)"),
    _F("observer.k_obs", "number", 10.0, low=0.0, low_open=True, high=1e4, unit="1/s",
       doc="k_obs of (25)"),
    _F("observer.initial_current_body_mps", "vector", [0.0, 0.0, 0.0], n=3, low=-20.0,
       high=20.0, unit="m/s", doc="v̂_c(0); ê(0) = e(0)"),
    _F("observer.estimate_rate", "choice", "certainty-equivalence",
       choices=("certainty-equivalence", "observer"),
       doc="the rate of v̂_c in the law, eq. (27): -S(ω)v̂_c, or the whole rate of (25) "
           "(docs/theory-currents.md)"),
    # simulation
    _F("simulation.mode", "choice", "continuous", choices=("continuous", "sampled"),
       doc="the paper's continuous loop, or sampled with a zero-order hold"),
    _F("simulation.dt_s", "number", 0.01, low=1e-6, high=1.0, unit="s", doc="RK4 step"),
    _F("simulation.control_period_s", "number", None, low=1e-6, high=100.0, unit="s",
       modes=SAMPLED, doc="a whole multiple of dt_s (default: dt_s)"),
    _F("simulation.t_max_s", "number", 2000.0, low=0.0, low_open=True, high=1e7, unit="s",
       doc="end of the run if the vehicle does not arrive"),
    _F("simulation.stop_radius_m", "special", "r_min", low=0.0, low_open=True, high=1e7,
       unit="m", doc="\"r_min\" (R_min of (14), or (23) with a current; with a non-diagonal "
                     "M also (81), proven without a current only) or metres"),
    _F("simulation.allow_inside_r_min", "bool", False,
       doc="accept a stop radius inside R_min, where the theorems do not hold"),
    _F("simulation.log_every", "integer", 10, low=1, high=1e9,
       doc="plant steps per logged row"),
    _F("simulation.stop_confirmations", "integer", 1, low=1, high=1e6,
       doc="the vehicle stops when this many consecutive fresh USBL fixes were inside the "
           "stop radius (an instant without a fix leaves the count as it is)"),
    # sensors (sampled mode)
    _F("sensors.dvl_sigma_mps", "number", 0.0, low=0.0, high=10.0, unit="m/s", modes=SAMPLED,
       doc="DVL noise, each axis"),
    _F("sensors.roll_pitch_sigma_deg", "number", 0.0, low=0.0, high=90.0, unit="deg",
       modes=SAMPLED, doc="AHRS roll and pitch noise"),
    _F("sensors.yaw_sigma_deg", "number", 0.0, low=0.0, high=180.0, unit="deg",
       modes=SAMPLED, doc="AHRS yaw noise"),
    _F("sensors.gyro_sigma_degps", "number", 0.0, low=0.0, high=1e3, unit="deg/s",
       modes=SAMPLED, doc="gyro noise"),
    _F("sensors.accelerometer", "bool", False, modes=SAMPLED,
       doc="Remark 3: measured v̇_r in ω̇_d"),
    _F("sensors.accel_sigma_mps2", "number", 0.0, low=0.0, high=100.0, unit="m/s^2",
       modes=SAMPLED, doc="accelerometer noise"),
    # the USBL link (sampled mode)
    _F("usbl.range_time_sigma_s", "number", 0.0, low=0.0, high=1.0, unit="s", modes=SAMPLED,
       doc="common mode: noise on the one-way travel time"),
    _F("usbl.range_sigma_m", "number", None, low=0.0, high=1500.0, unit="m", modes=SAMPLED,
       doc="instead of range_time_sigma_s, a datasheet's range noise: range_time_sigma_s = "
           "range_sigma_m / array.sound_speed_mps (the range is the assumed sound speed times "
           "the one-way travel time)"),
    _F("usbl.toa_sigma_s", "number", 0.0, low=0.0, high=0.01, unit="s", modes=SAMPLED,
       doc="differential mode: noise on each receiver's time of arrival"),
    _F("usbl.tdoa_sigma_s", "number", None, low=0.0, high=0.01 * SQRT2, unit="s",
       modes=SAMPLED,
       doc="instead of toa_sigma_s, a datasheet's noise per receiver pair (TDOA): toa_sigma_s "
           "= tdoa_sigma_s / √2 (a pair's TDOA is the difference of two independent times of "
           "arrival, σ_pair = √2 σ_receiver)"),
    _F("usbl.ping_period_s", "special", "control", low=1e-6, high=1e4, unit="s",
       modes=SAMPLED, doc="\"control\" or a whole multiple of the control period"),
    _F("usbl.acoustic_latency", "bool", False, modes=SAMPLED,
       doc="the reply arrives 2ρ/c after the ping"),
    _F("usbl.dropout_probability", "number", 0.0, low=0.0, high=1.0, modes=SAMPLED,
       doc="p0 of p = p0 + k ρ per ping"),
    _F("usbl.dropout_per_km", "number", 0.0, low=0.0, high=1e3, unit="1/km", modes=SAMPLED,
       doc="k of p = p0 + k ρ"),
    _F("usbl.outlier_probability", "number", 0.0, low=0.0, high=1.0, modes=SAMPLED,
       doc="chance a fix is an outlier"),
    _F("usbl.outlier_magnitude_m", "number", 10.0, low=0.0, high=1e4, unit="m", modes=SAMPLED,
       doc="how far an outlier is moved"),
    _F("usbl.gate", "choice", "none", choices=("none", "innovation"), modes=SAMPLED,
       doc="innovation gate on the fixes"),
    _F("usbl.gate_sigmas", "number", 4.0, low=0.0, low_open=True, high=1e3, modes=SAMPLED,
       doc="gate threshold g"),
    _F("usbl.gate_floor_m", "number", 1.0, low=0.0, low_open=True, high=1e4, unit="m",
       modes=SAMPLED, doc="floor of the gate's covariance"),
    _F("usbl.gate_max_rejections", "integer", 5, low=0, high=1e6, modes=SAMPLED,
       doc="after more rejections in a row the next fix is taken"),
    _F("usbl.sound_speed_error_mps", "number", 0.0, low=-500.0, high=500.0, unit="m/s",
       modes=SAMPLED, doc="true minus assumed sound speed"),
    _F("usbl.misalignment_deg", "vector", [0.0, 0.0, 0.0], n=3, low=-180.0, high=180.0,
       unit="deg", modes=SAMPLED, doc="the receivers turned by these ZYX angles"),
    _F("actuators.saturation", "bool", False, doc="clip each channel to the vehicle's limits"),
    _F("actuators.model", "choice", "ideal", choices=("ideal", "fins"),
       doc="τ applied as commanded, or through fins and propeller (moment ∝ u²; needs "
           "plant.model = \"full\")"),
    _F("actuators.fin_max_angle_deg", "number", None, low=0.0, low_open=True, high=90.0,
       unit="deg", modes=SAMPLED, doc="fins: overrides the vehicle's fin angle limit"),
    _F("actuators.fin_max_rate_degps", "number", None, low=0.0, low_open=True, high=1e4,
       unit="deg/s", modes=SAMPLED, doc="fins: overrides the vehicle's fin rate limit"),
    _F("uncertainty.fraction", "number", 0.0, low=0.0, high=0.9,
       doc="plant M, J and damping each times U(1-f, 1+f), drawn per run"),
    _F("uncertainty.mass_factors", "vector", None, n=3, low=0.0, low_open=True, high=10.0,
       doc="fixed factors on M's diagonal (give all four lists)"),
    _F("uncertainty.inertia_factors", "vector", None, n=3, low=0.0, low_open=True, high=10.0,
       doc="fixed factors on J's diagonal"),
    _F("uncertainty.linear_damping_factors", "vector", None, n=6, low=0.0, low_open=True,
       high=10.0, doc="fixed factors on the linear damping"),
    _F("uncertainty.quadratic_damping_factors", "vector", None, n=6, low=0.0, low_open=True,
       high=10.0, doc="fixed factors on the quadratic damping"),
    # the truth plant (plant_full.read_plant_section; docs/vehicles.md)
    _F("plant.model", "choice", "reduced", choices=("reduced", "full"),
       doc="the law's model class (2)/(17), or the vehicle's complete published 6-DOF model"),
    # the baseline laws' autopilots and guidance (baselines.BASELINE_KEYS)
    *[_F(f"baseline.{key}", "number", default, low=low, low_open=low_open, high=high, unit=unit,
         modes=SAMPLED, doc=doc)
      for key, (_, default, low, low_open, high, unit, doc) in BASELINE_KEYS.items()],
]
FIELD = {f.key: f for f in FIELDS}
HINTS = {"vehicle.mass_kg": " (M includes added mass: give vehicle.rigid_body_mass_kg and "
                            "vehicle.added_mass_kg, or vehicle.mass_matrix_kg)"}
SECTIONS = ("vehicle", "array", "target", "initial", "current", "controller", "observer",
            "simulation", "sensors", "usbl", "actuators", "uncertainty", "random", "plant",
            "baseline")


def did_you_mean(word, candidates):
    """" (did you mean X?)" for the nearest of ``candidates`` (difflib), or ""."""
    import difflib

    close = difflib.get_close_matches(str(word), list(candidates), n=1)
    return f" (did you mean {close[0]}?)" if close else ""


def _fmt(x):
    return f"{x:g}" if isinstance(x, float) else str(x)


def _range_text(f):
    lo = "" if f.low is None else f"{'>' if f.low_open else '>='} {_fmt(f.low)}"
    hi = "" if f.high is None else f"<= {_fmt(f.high)}"
    return " and ".join(x for x in (lo, hi) if x)


class _Section:
    """Reads the keys of one TOML table through the field table, remembering which were
    used to refuse the rest."""

    def __init__(self, data, name):
        if not isinstance(data, dict):
            raise ScenarioError(f"{name}: must be a table")
        self.data, self.name, self.used = data, name, set()

    def field(self, key):
        return f"{self.name}.{key}" if self.name else key

    def spec(self, key):
        return FIELD[self.field(key)]

    def has(self, key):
        return key in self.data

    def raw(self, key, default=None):
        self.used.add(key)
        return self.data.get(key, default)

    def sub(self, key):
        self.used.add(key)
        return _Section(self.data.get(key, {}), self.field(key))

    def finish(self):
        """Refuse the keys nobody read, listing the ones allowed here."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            where = self.name or "top level"
            prefix = f"{self.name}." if self.name else ""
            allowed = sorted(f.key[len(prefix):] for f in FIELDS if f.key.startswith(prefix)
                             and "." not in f.key[len(prefix):]) if self.name else sorted(
                self.used)
            hint = HINTS.get(self.field(unknown[0]), "") or did_you_mean(unknown[0], allowed)
            raise ScenarioError(f"{self.field(unknown[0])}: unknown key in {where}{hint}; "
                                f"allowed: {', '.join(allowed)}")

    def get(self, key):
        """The value of ``key`` read and checked as its Field says (its default if absent)."""
        f = self.spec(key)
        if not self.has(key):
            self.used.add(key)
            if f.default is REQUIRED:
                raise ScenarioError(f"{f.key}: required" + (f" ({f.doc})" if f.doc else ""))
            if f.default is None:
                return None
            if f.kind in ("vector", "matrix3"):
                return self._array(f, f.default)
            return f.default
        val = self.raw(key)
        if f.kind in ("number", "integer"):
            return self._number(f, val)
        if f.kind in ("vector", "matrix3"):
            return self._array(f, val)
        if f.kind == "choice":
            if not isinstance(val, str) or val not in f.choices:
                raise ScenarioError(f"{f.key}: must be one of "
                                    f"{', '.join(repr(a) for a in f.choices)}, got "
                                    f"{_short_repr(val)}")
            return val
        if f.kind == "bool":
            if not isinstance(val, bool):
                raise ScenarioError(f"{f.key}: must be true or false, got {_short_repr(val)}")
            return val
        if f.kind == "text":
            if not isinstance(val, str):
                raise ScenarioError(f"{f.key}: must be a string, got {_short_repr(val)}")
            return val
        raise AssertionError(f"{f.key} is read by its own code")

    @staticmethod
    def _number(f, val):
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ScenarioError(f"{f.key}: must be a number{f' ({f.unit})' if f.unit else ''}, "
                                f"got {_short_repr(val)}")
        try:
            x = float(val)
        except OverflowError:  # an int beyond float range: beyond every field's range
            x = float("inf") if val > 0 else float("-inf")
            if f.allow_inf:
                raise ScenarioError(f"{f.key}: must be {_range_text(f)} (or inf), got an "
                                    f"integer of {_digits(val)} digits") from None
        if f.kind == "integer" and not (np.isfinite(x) and x.is_integer()):
            raise ScenarioError(f"{f.key}: must be a whole number{_range_hint(f)}, got "
                                f"{_short_repr(val)}")
        return _check_range(f, x, val)

    @staticmethod
    def _array(f, val):
        shapes = ((f.n,),) if f.kind == "vector" else ((3,), (3, 3))
        what = f"a list of {f.n} numbers" if f.kind == "vector" else (
            "3 numbers (a diagonal) or a 3x3 list")
        try:
            bad = _has_bool(val) or isinstance(val, (str, bytes))
            arr = None if bad else np.array(val, dtype=float)
        except OverflowError:  # an int beyond float range
            raise ScenarioError(f"{f.key}: each value must be {_range_text(f)}, got "
                                f"{_short_repr(val)}") from None
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape not in shapes:
            raise ScenarioError(f"{f.key}: must be {what}, got {_short_repr(val)}")
        for x in arr.ravel():
            _check_range(f, float(x), val)
        return np.diag(arr) if f.kind == "matrix3" and arr.shape == (3,) else arr


def _has_bool(val):
    if isinstance(val, bool):
        return True
    if isinstance(val, (list, tuple)):
        return any(_has_bool(v) for v in val)
    return False


def _digits(n):
    """The number of decimal digits of the integer n, without converting it (Python
    refuses str() of more than 4300 digits)."""
    if n.bit_length() < 10_000:
        return len(str(abs(n)))
    return f"about {int(n.bit_length() * 0.30103)}"


def _short_repr(val):
    if isinstance(val, int) and not isinstance(val, bool) and val.bit_length() > 256:
        return f"an integer of {_digits(val)} digits"
    try:
        text = repr(val)
    except ValueError:  # a list holding an integer of more than 4300 digits
        return "(a value too large to show)"
    return text if len(text) <= 80 else text[:77] + "..."


# Nonzero magnitudes below this are refused: the model's products of two or three such
# numbers leave float64 (underflow), and no field means anything at that scale.
TINY = 1e-100


def _range_hint(f):
    text = _range_text(f)
    return f" {text}" if text else ""


def _check_range(f, x, shown):
    """x against its Field's finiteness and range; ``shown`` is what the user wrote."""
    where = f"{f.key}: " + ("each value " if f.kind in ("vector", "matrix3") else "")
    unit = f" {f.unit}" if f.unit and f.kind in ("number", "integer") else ""
    if np.isnan(x) or (np.isinf(x) and not (f.allow_inf and x > 0)):
        if np.isinf(x) and (f.low is not None or f.high is not None):
            raise ScenarioError(f"{where}must be {_range_text(f)}{unit}"
                                f"{' (or inf)' if f.allow_inf else ''}, got "
                                f"{_short_repr(shown)}")
        raise ScenarioError(f"{where}must be finite{' (or inf)' if f.allow_inf else ''}, "
                            f"got {_short_repr(shown)}")
    if x != 0.0 and abs(x) < TINY:
        raise ScenarioError(f"{where}must be 0 or at least {TINY:g} in magnitude (smaller "
                            f"numbers underflow in the model's products), got {_short_repr(shown)}")
    if np.isinf(x):
        return x
    if f.low is not None and (x <= f.low if f.low_open else x < f.low) or (
            f.high is not None and x > f.high):
        raise ScenarioError(f"{where}must be {_range_text(f)}{unit}, got {_short_repr(shown)}")
    return int(x) if f.kind == "integer" else x


def _number_of(field_key, val):
    """A ``special`` field's number, checked against its table entry."""
    f = FIELD[field_key]
    return _Section._number(dataclasses.replace(f, kind="number"), val)


def reference_markdown():
    """docs/scenario-reference.md, made from FIELDS (a test keeps the file current)."""
    lines = ["# Scenario reference", "",
             "Every key of a scenario file, from the loader's own field table "
             "(`usbl_homing.scenario.FIELDS`). Units are in the key names; angles are "
             "radians except keys ending in `_deg`. Unknown keys are refused; a key that the "
             "chosen `simulation.mode` does not use is refused, never ignored. "
             "The `[random]` table is described in docs/campaigns.md.", ""]
    section = None
    for f in FIELDS:
        sec = f.key.split(".")[0] if "." in f.key else "top level"
        if sec != section:
            section = sec
            lines += ["", f"## `[{sec}]`" if sec != "top level" else "## top level", "",
                      "| key | kind | default | allowed | unit | modes | meaning |",
                      "|---|---|---|---|---|---|---|"]
        default = ("required" if f.default is REQUIRED else "—" if f.default is None
                   else json.dumps(f.default) if not isinstance(f.default, float)
                   else _fmt(f.default))
        allowed = ", ".join(f"`{c}`" for c in f.choices) if f.choices else _range_text(f)
        if f.allow_inf:
            allowed += " (or inf)"
        kind = f"vector({f.n})" if f.kind == "vector" else f.kind
        modes = "sampled" if f.modes == SAMPLED else "all"
        name = f.key.split(".", 1)[-1]
        lines.append(f"| `{name}` | {kind} | {default} | {allowed} | {f.unit} | {modes} | "
                     f"{f.doc} |")
    return "\n".join(lines + _array_presets_markdown()) + "\n"


# What array.radius_m means for each array.preset (usbl.ARRAY_PRESETS builds the receivers)
ARRAY_PRESET_GEOMETRY = {
    "hemisphere17": "the radius of the hemisphere: 1 receiver on its pole at [r, 0, 0] and two "
                    "rings of 8, at 45° and 90° from +x, 45° apart in azimuth (the 90° ring "
                    "lies in the y-z plane)",
    "sharp17": "the radius of the base circle: 1 receiver at the tip [r, 0, 0] and 16 on a "
               "circle of radius r in the y-z plane (x = 0), 22.5° apart",
    "tetrahedron4": "the radius of the sphere the regular tetrahedron is inscribed in (the "
                    "distance of every receiver from the acoustic centre): one vertex at "
                    "[r, 0, 0], three at x = -r/3; edge = r √(8/3)",
}


def _array_presets_markdown():
    """The array presets' geometry, with numbers computed from usbl.ARRAY_PRESETS."""
    r = FIELD["array.radius_m"].default
    lines = ["", "## Array presets (`[array] preset`, `radius_m`)", "",
             "Receiver positions are in the array frame (body axes: x forward, y starboard, "
             "z down) about the acoustic centre, which sits at `array.mount_position_m` in the "
             "body. The baselines are at the default `radius_m` = "
             f"{_fmt(r)} m and scale with it.", "",
             "| preset | receivers | `radius_m` is | baselines at r = "
             f"{_fmt(r)} m: shortest, longest | receivers' x (extent along the axis) |",
             "|---|---|---|---|---|"]
    for name in sorted(ARRAY_PRESETS):
        pts = ARRAY_PRESETS[name](r)
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)[np.triu_indices(len(pts), 1)]
        xs = np.unique(np.round(pts[:, 0], 12))
        lines.append(f"| `{name}` | {len(pts)} | {ARRAY_PRESET_GEOMETRY[name]} | "
                     f"{d.min():.4g} m, {d.max():.4g} m | "
                     f"{', '.join(f'{x:.4g}' for x in xs)} m |")
    return lines


def _positive_definite(field, A, symmetric=True):
    if symmetric and not np.allclose(A, A.T, rtol=1e-12, atol=0.0):
        raise ScenarioError(f"{field}: must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (A + A.T))
    if not np.all(np.isfinite(eig)) or eig[0] <= 0.0:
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
    user's samples (times_s, velocities_ned), held at the ends. ``interpolation`` (series and
    gauss-markov): ``linear`` or ``cubic`` (a C² clamped spline; see
    ``model.current.current_pieces``).
    """

    model: str = "constant"
    mean_ned: np.ndarray = None
    time_constant_s: float = 600.0
    sigma_mps: float = 0.0
    sample_period_s: float = 10.0
    times_s: np.ndarray = None
    velocities_ned: np.ndarray = None
    interpolation: str = "linear"

    def table(self, t_max, rng=None):
        """The samples, rows [t, v_n, v_e, v_d] (``model.current.current_pieces`` interpolates)."""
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


def _read_current(sec, t_max):
    model = sec.get("model")
    mean = sec.get("velocity_ned_mps")
    if model == "constant":
        return CurrentModel(model=model, mean_ned=mean)
    interpolation = sec.get("interpolation")
    if model == "gauss-markov":
        T = sec.get("sample_period_s")
        if t_max / T > 1e6:
            raise ScenarioError(f"current.sample_period_s: {T:g} s over simulation.t_max_s = "
                                f"{t_max:g} s makes {t_max / T:.3g} samples (at most 1e6); "
                                "use a longer period")
        return CurrentModel(model=model, mean_ned=mean, time_constant_s=sec.get("time_constant_s"),
                            sigma_mps=sec.get("sigma_mps"), sample_period_s=T,
                            interpolation=interpolation)
    times = sec.raw("times_s")
    vels = sec.raw("velocities_ned_mps")
    try:
        times = None if _has_bool(times) else np.array(times, dtype=float)
        vels = None if _has_bool(vels) else np.array(vels, dtype=float)
    except (TypeError, ValueError, OverflowError):
        times = vels = None
    if times is None or times.ndim != 1 or times.size < 1 or times.size > 1_000_000:
        raise ScenarioError("current.times_s: must be a list of 1 to 1e6 times in seconds")
    for x in times:
        _number_of("current.times_s", float(x))
    if np.any(np.diff(times) <= 0):
        raise ScenarioError("current.times_s: must be strictly increasing")
    if vels is None or vels.shape != (times.size, 3):
        raise ScenarioError(f"current.velocities_ned_mps: must be {times.size} rows of "
                            "[v_n, v_e, v_d] (one per current.times_s)")
    for x in vels.ravel():
        _number_of("current.velocities_ned_mps", float(x))
    return CurrentModel(model=model, mean_ned=vels[0], times_s=times, velocities_ned=vels,
                        interpolation=interpolation)


def _near_limit_warning(current, current_mode, gains, speed_c, r_min):
    """The text of a warning for a current at or above controller.current_limit V_d (below
    V_d: a constant one at V_d is refused, a series warned by ``speed_warning``), or None.
    ``speed_c``: the largest sampled speed; a cubic spline is also checked between samples."""
    Vd, limit = gains.desired_speed, gains.current_limit
    if speed_c >= Vd:  # refused, or already warned with its times
        return None
    between = ""
    if current.model == "series" and current.interpolation == "cubic":
        pieces = current_pieces(current.table(0.0), "cubic")
        tau = np.linspace(0.0, 1.0, 33)[:, None] * np.diff(pieces[:, 0])[None, :]  # 33 x K
        poly = [pieces[:-1, 1 + 3 * j:4 + 3 * j] for j in range(4)]  # K x 3 each
        c = sum(poly[j][None, :, :] * tau[:, :, None] ** j for j in range(4))
        spline_speed = float(np.max(np.linalg.norm(c, axis=2)))
        if spline_speed > speed_c:
            speed_c, between = spline_speed, " (the cubic spline, between samples)"
    if current_mode == "none" or current.model == "gauss-markov" or speed_c < limit * Vd:
        return None
    head = (f"current: |v_c| reaches {speed_c:.4g} m/s{between}, at or above "
            f"controller.current_limit x V_d = {limit * Vd:.4g} m/s")
    if speed_c >= Vd:
        return (f"{head} and V_d = {Vd:g} m/s (Appendix G): there the law scales the current "
                f"it uses back to controller.current_limit x V_d; the theorems hold outside "
                f"R_min = {r_min:.4g} m of (23) only while |v_c| < V_d")
    tail = (f"the ground speed toward the target can fall to V_d - |v_c| = {Vd - speed_c:.3g} "
            f"m/s; the theorems hold outside R_min = {r_min:.4g} m of (23)")
    if current_mode == "known":
        return (f"{head}: a known current is used as given (the guard is for estimates) and "
                f"the law is defined while |v_c| < V_d = {Vd:g} m/s (Appendix G); {tail}")
    return (f"{head}: the observer's estimate of it is scaled back to that speed by the "
            f"estimate guard (eq. 27), so the law will not use the true current (raise "
            f"controller.current_limit, < 1); {tail}")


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


def _datasheet_value(us, key, sound_speed):
    """usbl.KEY, or its datasheet alternative (DATASHEET_KEYS) converted; both: refused."""
    alt = next((a for a, (k, _) in DATASHEET_KEYS.items() if k == key), None)
    if alt is None or not us.has(alt):
        return us.get(key)
    if us.has(key):
        raise ScenarioError(f"usbl.{alt}: give either usbl.{alt} or usbl.{key} (the same noise "
                            f"in other units: {key} = {alt} {DATASHEET_KEYS[alt][1]}), not both")
    given = us.get(alt)
    value = given / sound_speed if alt == "range_sigma_m" else given / SQRT2
    f = FIELD[f"usbl.{key}"]
    if value > f.high:
        raise ScenarioError(f"usbl.{alt}: {given:g} makes usbl.{key} = {value:.6g} s, above "
                            f"its limit {f.high:g} s; give at most {f.high * given / value:.6g}"
                           f"{' m' if alt == 'range_sigma_m' else ' s'}")
    return value


def _read_realism(top, control_period, sound_speed=1500.0):
    se = top.sub("sensors")
    kw = dict(
        dvl_sigma=se.get("dvl_sigma_mps"),
        roll_pitch_sigma=np.deg2rad(se.get("roll_pitch_sigma_deg")),
        yaw_sigma=np.deg2rad(se.get("yaw_sigma_deg")),
        gyro_sigma=np.deg2rad(se.get("gyro_sigma_degps")),
        use_accel=se.get("accelerometer"),
        accel_sigma=se.get("accel_sigma_mps2"),
    )
    se.finish()
    us = top.sub("usbl")
    ping = us.raw("ping_period_s", "control")
    if ping == "control":
        ping = None
    else:
        if isinstance(ping, str):
            raise ScenarioError(f"usbl.ping_period_s: must be \"control\" or a number of seconds, "
                                f"got {_short_repr(ping)}")
        ping = _number_of("usbl.ping_period_s", ping)
        ratio = ping / control_period
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ScenarioError(f"usbl.ping_period_s: must be \"control\" or a whole multiple "
                                f"(>= 1) of simulation.control_period_s = {control_period:g} s, "
                                f"got {ping:g} s")
    kw.update(
        range_time_sigma=_datasheet_value(us, "range_time_sigma_s", sound_speed),
        toa_sigma=_datasheet_value(us, "toa_sigma_s", sound_speed),
        ping_period=ping,
        latency=us.get("acoustic_latency"),
        dropout_probability=us.get("dropout_probability"),
        dropout_per_km=us.get("dropout_per_km"),
        outlier_probability=us.get("outlier_probability"),
        outlier_magnitude=us.get("outlier_magnitude_m"),
        gate=us.get("gate"),
        gate_sigmas=us.get("gate_sigmas"),
        gate_floor=us.get("gate_floor_m"),
        gate_max_rejections=us.get("gate_max_rejections"),
        sound_speed_error=us.get("sound_speed_error_mps"),
        misalignment=np.deg2rad(us.get("misalignment_deg")),
    )
    us.finish()
    ac = top.sub("actuators")
    kw["saturation"] = ac.get("saturation")
    ac.raw("model"), ac.raw("fin_max_angle_deg"), ac.raw("fin_max_rate_degps")  # plant_full
    ac.finish()
    un = top.sub("uncertainty")
    kw["uncertainty"] = un.get("fraction")
    names = ("mass_factors", "inertia_factors", "linear_damping_factors",
             "quadratic_damping_factors")
    fixed = {key: un.get(key) for key in names if un.has(key)}
    if fixed and len(fixed) != 4:
        missing = sorted(set(names) - set(fixed))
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
    # a start relative to the target: initial = target + r [cos e cos b, cos e sin b, -sin e]
    "start_range_m": 1,
    "start_bearing_deg": 1,  # from the target to the start, clockwise from north
    "start_elevation_deg": 1,  # of the start above the target
    "current_speed_mps": 1,  # horizontal speed
    "current_direction_deg": 1,  # where the water flows toward, clockwise from north
}
POLAR_START = ("start_range_m", "start_bearing_deg", "start_elevation_deg")
RANDOM_BOUND = 1e7  # |every drawn parameter| (m, deg, m/s)


# The scenario field each draw replaces (its range bounds the draw's support).
RANDOM_FIELDS = {"initial_position_ned_m": "initial.position_ned_m",
                 "initial_euler_deg": "initial.euler_deg",
                 "initial_velocity_body_mps": "initial.velocity_body_mps",
                 "initial_angular_velocity_body_radps": "initial.angular_velocity_body_radps",
                 "target_position_ned_m": "target.position_ned_m"}
NORMAL_REACH = 6.0  # a normal draw's support is taken as mean ± 6 std (P(beyond) = 2e-9)


@dataclass(frozen=True, eq=False)
class Distribution:
    """``uniform`` on [low, high] or ``normal`` (mean, std), elementwise. ``field``: the
    scenario field the draw replaces; a value outside its range (a normal's tail beyond
    NORMAL_REACH std) is refused when drawn, naming it (the run is then ``invalid``)."""

    kind: str
    a: np.ndarray
    b: np.ndarray
    field: str = None

    def support(self):
        if self.kind == "uniform":
            return self.a, self.b
        return self.a - NORMAL_REACH * self.b, self.a + NORMAL_REACH * self.b

    def draw(self, rng):
        if self.kind == "uniform":
            x = rng.uniform(self.a, self.b)
        else:
            x = rng.normal(self.a, self.b)
        if self.field is not None:
            for v in np.atleast_1d(x):
                _check_range(FIELD[self.field], float(v), float(v))
        return x


def _support_check(key, dist, field_key):
    """Refuse a draw whose support leaves the range of the field it replaces."""
    f = FIELD[field_key]
    lo, hi = dist.support()
    if (f.low is not None and np.any(lo < f.low)) or (f.high is not None and np.any(hi > f.high)):
        reach = "" if dist.kind == "uniform" else f" (mean ± {NORMAL_REACH:g} std)"
        lo_t = np.round(np.atleast_1d(lo), 6).tolist()
        hi_t = np.round(np.atleast_1d(hi), 6).tolist()
        raise ScenarioError(f"random.{key}: the draws reach {lo_t} to {hi_t}{reach}, outside "
                            f"{field_key}'s range ({_range_text(f)}{' ' + f.unit if f.unit else ''}"
                            "); narrow the distribution")


def _read_random(sec, Vd, current, target_ned):
    out = {}
    for key in list(sec.data):
        if key not in RANDOM_KEYS:
            raise ScenarioError(f"random.{key}: unknown key{did_you_mean(key, RANDOM_KEYS)}; "
                                f"allowed: {', '.join(RANDOM_KEYS)}")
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
            pair = None if _has_bool(val) else np.array(val, dtype=float)
        except (TypeError, ValueError, OverflowError):
            pair = None
        shape = (2,) if n == 1 else (2, n)
        if pair is None or pair.shape != shape or not np.all(np.isfinite(pair)) or np.any(
                np.abs(pair) > RANDOM_BOUND):
            what = "2 numbers" if n == 1 else f"2 lists of {n} numbers"
            raise ScenarioError(f"{field}: {kind} needs {what}, finite and within "
                                f"±{RANDOM_BOUND:g}, got {_short_repr(val)}")
        a, b = pair[0], pair[1]
        if kind == "uniform" and np.any(b < a):
            raise ScenarioError(f"{field}: uniform needs low <= high, got {_short_repr(val)}")
        if kind == "normal" and np.any(b < 0):
            raise ScenarioError(f"{field}: normal needs std >= 0, got {_short_repr(val)}")
        out[key] = Distribution(kind, a, b, RANDOM_FIELDS.get(key))
        if key in RANDOM_FIELDS:
            _support_check(key, out[key], RANDOM_FIELDS[key])
    if "start_range_m" in out:
        dist = out["start_range_m"]
        if dist.kind != "uniform" or dist.a <= 0:
            raise ScenarioError("random.start_range_m: must be uniform on [low, high] with "
                                "low > 0 m")
        # initial = target + r u (|u| = 1) stays inside initial.position_ned_m's box
        f = FIELD["initial.position_ned_m"]
        target = out.get("target_position_ned_m")
        reach = (np.max(np.abs(np.concatenate(target.support()))) if target is not None
                 else float(np.max(np.abs(target_ned))))
        if reach + float(dist.b) > f.high:
            raise ScenarioError(f"random.start_range_m: a start {float(dist.b):g} m from a "
                                f"target up to {reach:g} m from the origin can leave "
                                f"initial.position_ned_m's range ({_range_text(f)} m); use "
                                f"high <= {f.high - reach:g} m")
    if "initial_position_ned_m" in out and any(k in out for k in POLAR_START):
        raise ScenarioError("random.start_range_m: give either random.initial_position_ned_m "
                            "or the polar start (start_range_m, start_bearing_deg, "
                            "start_elevation_deg), not both")
    vz = float(current.mean_ned[2])
    if "current_speed_mps" in out:
        dist = out["current_speed_mps"]
        if dist.kind != "uniform" or dist.a < 0 or dist.b ** 2 + vz ** 2 >= Vd ** 2:
            raise ScenarioError(
                f"random.current_speed_mps: must be uniform on [low, high] with 0 <= low and "
                f"sqrt(high² + v_d²) < controller.desired_speed_mps = {Vd:g} m/s (V_d > V_c, "
                f"Appendix G; v_d = {vz:g} m/s, the vertical current kept from "
                "current.velocity_ned_mps)")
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
    estimate_rate: str = "certainty-equivalence"  # the v̂_c rate fed to the law, eq. (27)
    stop_confirmations: int = 1  # consecutive control instants inside before stopping
    plant: object = None  # plant_full.PlantSpec: [plant] model, [actuators] model
    law: str = "batista2009"  # controller.law: baselines.LAWS
    baseline: object = None  # baselines.BaselineGains (used by the baseline laws)
    base_dir: str = "."  # the directory the file names of ``source`` are relative to

    @property
    def control_steps(self):
        return int(round(self.control_period / self.dt))


_MODEL_KEYS = ("linear_damping", "quadratic_damping", "weight_N", "buoyancy_N",
               "center_of_buoyancy_m")
_ACTUATOR_KEYS = ("max_force_N", "max_torque_Nm")
# M = M_RB + M_A and J = J_RB + J_A: given whole, or as the two parts the literature lists
_SUMS = {"mass_matrix_kg": ("rigid_body_mass_kg", "added_mass_kg"),
         "inertia_kgm2": ("rigid_body_inertia_kgm2", "added_inertia_kgm2")}


class VehicleWarning(UserWarning):
    """A vehicle that runs but may not do what the user expects (e.g. W != B)."""


def _read_vehicle(sec, base_dir):
    preset = sec.raw("preset")
    vfile = sec.raw("file")
    sec.raw("full")  # the full model's tables: plant_full.read_plant_section
    where = "vehicle"
    base = {}
    name = "custom"
    source = ""
    if preset is not None and vfile is not None:
        raise ScenarioError("vehicle.file: give either vehicle.preset or vehicle.file, not both")
    if vfile is not None and not isinstance(vfile, str):
        raise ScenarioError(f"vehicle.file: must be a path (a string), got {_short_repr(vfile)}")
    if vfile is not None and not vfile.strip():
        raise ScenarioError(f"vehicle.file: empty ({vfile!r}); give the path of a vehicle file "
                            "(relative to the scenario file), or vehicle.preset")
    if preset is not None or vfile is not None:
        if preset is not None and not isinstance(preset, str):
            raise ScenarioError(f"vehicle.preset: must be one of {', '.join(vehicle_presets())}, "
                                f"got {_short_repr(preset)}")
        path = None if vfile is None else (Path(base_dir) / vfile)
        data = _vehicle_file(preset, path)
        where = "vehicle.file" if vfile is not None else f"vehicle preset {preset!r}"
        if not isinstance(data.get("model", {}), dict):
            raise ScenarioError(f"{where}: [model] must be a table")
        for key in data.get("model", {}):
            if f"vehicle.{key}" not in FIELD or key in ("preset", "file", "ballast"):
                allowed = _MODEL_KEYS + tuple(_SUMS) + tuple(p for v in _SUMS.values() for p in v)
                raise ScenarioError(f"{where}: [model].{key} is not a vehicle key"
                                    f"{did_you_mean(key, allowed)}; allowed: "
                                    f"{', '.join(allowed)}")
        base.update(data.get("model", {}))
        base.update({k: v for k, v in data.get("actuators", {}).items() if k in _ACTUATOR_KEYS})
        name = data.get("name", preset or Path(vfile).stem)
        source = data.get("source", {}).get("citation", "")
    where = where if (preset is not None or vfile is not None) else "vehicle"
    merged = _Section(base, "vehicle")
    for key in _MODEL_KEYS + _ACTUATOR_KEYS:
        if sec.has(key):
            base[key] = sec.raw(key)
    sums = {}
    for whole, (rb, added) in _SUMS.items():
        # the user's [vehicle] keys first, then the preset's (or file's) [model]
        for layer, label in ((sec, "vehicle"), (merged, where)):
            parts = [k for k in (rb, added) if layer.has(k)]
            if parts and layer.has(whole) and layer is sec:
                raise ScenarioError(f"vehicle.{parts[0]}: give either vehicle.{whole} or "
                                    f"vehicle.{rb} and vehicle.{added}, not both")
            if len(parts) == 1:
                other = added if parts[0] == rb else rb
                raise ScenarioError(f"vehicle.{other}: required with {parts[0]} in {label} "
                                    f"({whole} = {rb} + {added})")
            if parts:
                sums[whole] = layer.get(rb) + layer.get(added)
                break
            if layer.has(whole):
                sums[whole] = layer.get(whole)
                break
        if whole not in sums:
            raise ScenarioError(f"vehicle.{whole}: required (no vehicle.preset gives it; or give "
                                f"vehicle.{rb} and vehicle.{added})")
    for key in _MODEL_KEYS:
        if key not in base:
            raise ScenarioError(f"vehicle.{key}: required (no vehicle.preset gives it)")
    weight, buoyancy = merged.get("weight_N"), merged.get("buoyancy_N")
    ballast = sec.get("ballast")
    if ballast == "neutral":
        if sec.has("buoyancy_N"):
            raise ScenarioError("vehicle.ballast: \"neutral\" sets buoyancy_N = weight_N; do "
                                "not give vehicle.buoyancy_N too")
        buoyancy = weight
    try:
        return Vehicle(
            name=name, M=sums["mass_matrix_kg"], J=sums["inertia_kgm2"],
            linear_damping=merged.get("linear_damping"),
            quadratic_damping=merged.get("quadratic_damping"),
            weight_N=weight, buoyancy_N=buoyancy, r_B=merged.get("center_of_buoyancy_m"),
            max_force_N=merged.get("max_force_N"), max_torque_Nm=merged.get("max_torque_Nm"),
            source=source,
        )
    except ParameterError as exc:
        raise ScenarioError(f"vehicle.{exc}") from None


def _read_array(sec):
    preset = sec.get("preset")
    if preset is not None and sec.has("receivers_m"):
        raise ScenarioError("array.receivers_m: give either array.preset or array.receivers_m, "
                            "not both")
    if preset is not None:
        receivers = ARRAY_PRESETS[preset](sec.get("radius_m"))
    else:
        val = sec.raw("receivers_m")
        try:
            receivers = None if _has_bool(val) or val is None else np.array(val, dtype=float)
        except (TypeError, ValueError, OverflowError):
            receivers = None
        if receivers is None or receivers.ndim != 2 or receivers.shape[1] != 3 or \
                receivers.shape[0] > 1000:
            raise ScenarioError(f"array.receivers_m: give array.preset (one of "
                                f"{', '.join(sorted(ARRAY_PRESETS))}) or a list of 4 to 1000 "
                                "[x, y, z] receiver positions in metres")
        for x in receivers.ravel():
            _number_of("array.receivers_m", float(x))
    try:
        return ReceiverArray(
            receivers_m=receivers, mount_m=sec.get("mount_position_m"),
            sound_speed_mps=sec.get("sound_speed_mps"),
            measurement_model=sec.get("measurement_model"))
    except ParameterError as exc:
        raise ScenarioError(str(exc)) from None


MAX_TEXT_BYTES = 50_000_000  # a scenario, vehicle or topics file


def _read_text(path, label):
    """A text file's contents (a scenario, a vehicle file, a topics map): UTF-8, at most
    MAX_TEXT_BYTES (no more is read, so a huge or endless file is no MemoryError), or a
    one-line ScenarioError starting with ``label``."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_TEXT_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{label}: cannot read the file ({exc.strerror})") from None
    if len(raw) > MAX_TEXT_BYTES:
        raise ScenarioError(f"{label}: more than {MAX_TEXT_BYTES} bytes, too large for a "
                            "text file of settings")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{label}: not a UTF-8 text file (byte {exc.start}); these files "
                            "are TOML (or YAML) in UTF-8") from None


def load_scenario(source, name=None):
    """Load a scenario from a preset name, a path to a TOML file, or a parsed dict (a
    ``vehicle.file`` is then relative to the working directory)."""
    base_dir = "."
    if isinstance(source, dict):
        check_tree(source)
        data = source
    else:
        text = None
        path = Path(str(source))
        if isinstance(source, str) and source in scenario_presets():  # ./NAME: the file
            text = preset_text(source)
            name = name or source
        else:
            if not path.is_file():
                raise ScenarioError(f"{source}: no such scenario file or preset (presets: "
                                    f"{', '.join(scenario_presets())})")
            text = _read_text(path, str(source))
            name = name or path.stem
            base_dir = path.parent
        data = parse_toml(text, str(source))
    with np.errstate(all="raise"):  # no NumPy RuntimeWarning reaches the user
        try:
            return _build(data, name, base_dir)
        except FloatingPointError as exc:
            raise ScenarioError(f"a value is out of the range the model can compute with "
                                f"({exc}){_extreme_values(data)}; check the magnitudes of the "
                                "numbers given") from None


def _extreme_values(data):
    """The text naming the given numbers of the smallest and the largest nonzero magnitude
    (the likely cause of an overflow or underflow), or ''."""
    found = []
    stack = [(data, "")]
    while stack:
        node, where = stack.pop()
        if isinstance(node, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k)) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, where) for v in node)
        elif isinstance(node, (int, float)) and not isinstance(node, bool) and node != 0 \
                and np.isfinite(node):
            found.append((abs(float(node)), where, node))
    if not found:
        return ""
    small, big = min(found), max(found)
    return f": the smallest magnitude given is {small[1]} = {small[2]:g}, the largest " \
           f"{big[1]} = {big[2]:g}"


def check_control_period(period, dt, name="simulation.control_period_s"):
    """A control period as the loader reads one: a number in its field's range and a whole
    multiple (>= 1) of dt; returned as a float, or a ScenarioError starting with ``name``."""
    f = dataclasses.replace(FIELD["simulation.control_period_s"], key=name)
    period = _Section._number(f, period)
    ratio = period / dt
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ScenarioError(f"{name}: must be a whole multiple (>= 1) of simulation.dt_s = "
                            f"{dt:g} s, got {period:g} s")
    return period


def _check_modes(data, mode, dt):
    """A key that the chosen mode does not use is refused, never ignored (unless it holds
    its default, which changes nothing)."""
    for f in FIELDS:
        if mode in f.modes or "." not in f.key:
            continue
        sec, key = f.key.split(".", 1)
        if isinstance(data.get(sec), dict) and key in data[sec] and not (
                f.default is not None and data[sec][key] == f.default):
            if f.key == "simulation.control_period_s" and data[sec][key] == dt:
                continue  # the continuous loop's control period is dt: nothing ignored
            raise ScenarioError(f"{f.key}: used only in simulation.mode = \"{f.modes[0]}\" "
                                f"(this scenario is \"{mode}\"); remove it or change the mode")


# ---------------------------------------------------------------- the truth plant

def read_plant_section(plant, actuators, vehicle, mode, realism, base_dir="."):
    """Read ``[plant] model`` and ``[actuators] model / fin_max_angle_deg /
    fin_max_rate_degps`` (scenario sections, their Fields in scenario.FIELDS), with the
    vehicle section for ``vehicle.preset``, ``vehicle.file`` or a user's ``[vehicle.full]``.
    Returns a PlantSpec; raises ScenarioError naming the field."""
    model = plant.get("model")
    plant.finish()
    act = actuators.get("model")
    max_angle, max_rate = (actuators.get(k) for k in ("fin_max_angle_deg",
                                                        "fin_max_rate_degps"))
    given = "actuators.fin_max_angle_deg" if max_angle is not None else (
        "actuators.fin_max_rate_degps" if max_rate is not None else None)
    max_angle = None if max_angle is None else float(np.deg2rad(max_angle))
    max_rate = None if max_rate is None else float(np.deg2rad(max_rate))
    if model == "reduced" and act != "ideal":
        raise ScenarioError("actuators.model: \"fins\" needs plant.model = \"full\" (fins "
                            "act through the full model's u² force terms)")
    if act != "fins" and given:
        raise ScenarioError(f"{given}: only with actuators.model = \"fins\"")
    if model == "reduced":
        if vehicle.has("full"):
            raise ScenarioError("vehicle.full: used only with plant.model = \"full\"")
        return PlantSpec()
    if act == "fins" and mode != "sampled":
        raise ScenarioError("actuators.model: \"fins\" needs simulation.mode = \"sampled\" (fin "
                            "angles are rate-limited states updated between plant steps)")
    if realism.uncertainty > 0 or realism.fixed_factors:
        raise ScenarioError("uncertainty.fraction: the parameter draws perturb the reduced "
                            "plant only; with plant.model = \"full\" set it to 0 (the full "
                            "model is itself the departure from the law's nominal model)")
    if realism.use_accel:
        raise ScenarioError("sensors.accelerometer: not available with plant.model = \"full\" "
                            "(the accelerometer is modelled from the reduced plant)")
    try:
        if vehicle.has("full"):
            full = full_model_from_table(vehicle.raw("full"), "vehicle.full")
        elif vehicle.has("preset"):
            full = preset_full_model(vehicle.raw("preset"))
        elif vehicle.has("file"):
            path = Path(base_dir) / vehicle.raw("file")
            data = _vehicle_file(None, path)
            if "full" not in data:
                raise ScenarioError(f"vehicle.file: {path} has no [full] tables (needed by "
                                    "plant.model = \"full\")")
            full = full_model_from_table(data["full"], f"vehicle.file: {path}: full",
                                         data.get("name", path.stem))
        else:
            raise ScenarioError("vehicle.full: required with plant.model = \"full\" (the "
                                "preset's or your own coefficient tables)")
    except ParameterError as exc:
        raise ScenarioError(str(exc)) from None
    if act == "fins" and not np.any(full.fins["uu"]):
        raise ScenarioError("vehicle.full.fins: actuators.model = \"fins\" needs fin "
                            "coefficients")
    return PlantSpec(model=model, actuators=act, full=full, fin_max_angle=max_angle,
                     fin_max_rate=max_rate)


def _build(data, default_name, base_dir="."):
    unknown = sorted(set(data) - {"name", "description", *SECTIONS})
    if unknown:
        hint = did_you_mean(unknown[0], ("name", "description", *SECTIONS))
        raise ScenarioError(f"{unknown[0]}: unknown key at top level{hint}; allowed: name, "
                            f"description, {', '.join(SECTIONS)}")
    top = _Section(data, "")
    name = top.get("name") or default_name or "scenario"
    description = top.get("description")

    sim = top.sub("simulation")
    mode = sim.get("mode")
    dt = sim.get("dt_s")
    _check_modes(data, mode, dt)

    vs = top.sub("vehicle")
    vehicle = _read_vehicle(vs, base_dir)
    vs.finish()
    array_sec = top.sub("array")
    array = _read_array(array_sec)
    array_sec.finish()

    tg = top.sub("target")
    target = tg.get("position_ned_m")
    tg.finish()

    ini = top.sub("initial")
    p0 = ini.get("position_ned_m")
    euler0 = np.deg2rad(ini.get("euler_deg"))
    v0 = ini.get("velocity_body_mps")
    w0 = ini.get("angular_velocity_body_radps")
    d20 = ini.raw("free_direction_body", "level")
    if isinstance(d20, str):
        if d20 not in ("level", "minimal-rotation"):
            raise ScenarioError(f"initial.free_direction_body: must be \"level\", "
                                f"\"minimal-rotation\" or a vector [x, y, z], got {d20!r}")
    else:
        d20 = _Section._array(dataclasses.replace(FIELD["initial.free_direction_body"],
                                                  kind="vector", n=3), d20)
        if np.linalg.norm(d20) == 0.0:
            raise ScenarioError("initial.free_direction_body: must be a nonzero vector")
    ini.finish()

    control_period = sim.get("control_period_s") if sim.has("control_period_s") else dt
    check_control_period(control_period, dt)
    t_max = sim.get("t_max_s")
    log_every = sim.get("log_every")

    cur = top.sub("current")
    current = _read_current(cur, t_max)
    cur.finish()
    current_ned = current.mean_ned

    ctl = top.sub("controller")
    Vd = ctl.get("desired_speed_mps")
    k1 = ctl.get("k1")
    K2 = _positive_definite("controller.K2", ctl.get("K2"))
    K3 = _positive_definite("controller.K3", ctl.get("K3"), symmetric=False)
    current_mode = ctl.get("current")
    current_limit = ctl.get("current_limit")
    law = ctl.get("law")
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
    k_obs = obs.get("k_obs")
    vc_hat0 = obs.get("initial_current_body_mps")
    estimate_rate = obs.get("estimate_rate")
    obs.finish()

    rnd = top.sub("random")
    random_spec = _read_random(rnd, Vd, current, target)
    drawn_current = any(k in random_spec for k in ("current_speed_mps", "current_direction_deg"))
    with_current = (speed_c > 0.0 or current.model != "constant" or current_mode != "none"
                    or drawn_current)
    r_min = vehicle.r_min(Vd, with_current=with_current)
    condition = "(23)" if with_current else "(14)"
    near = _near_limit_warning(current, current_mode, gains, speed_c, r_min)
    if near:
        warnings.warn(near, CurrentWarning, stacklevel=3)
    stop_raw = sim.raw("stop_radius_m", "r_min")
    if stop_raw == "r_min":
        stop_radius = r_min
    elif isinstance(stop_raw, (int, float)) and not isinstance(stop_raw, bool):
        stop_radius = _number_of("simulation.stop_radius_m", stop_raw)
    else:
        raise ScenarioError(f"simulation.stop_radius_m: must be \"r_min\" or a number of metres, "
                            f"got {_short_repr(stop_raw)}")
    allow_inside = sim.get("allow_inside_r_min")
    stop_confirmations = sim.get("stop_confirmations")
    sim.finish()
    try:
        baseline = read_baseline(top, law, mode, vehicle, Vd, control_period, ScenarioError)
    except FloatingPointError:  # the baselines' gain rule divides by the yaw damping N_r
        lin = vehicle.linear_damping
        what = ("N_r = 0 (yaw)" if lin[5] == 0.0 else
                f"[K_p, M_q, N_r] = {lin[3:6].tolist()}")
        if law != "batista2009" or data.get("baseline"):
            raise ScenarioError(
                f"vehicle.linear_damping: {what} leaves the baseline laws' gain rule undefined "
                "(its heading bandwidth is N_r / J_zz, docs/comparison.md); give N_r > 0") \
                from None
        baseline = None  # the paper's law does not use the baselines' gains
    realism = _read_realism(top, control_period, array.sound_speed_mps)
    if realism.saturation and not (np.isfinite(vehicle.max_force_N)
                                   and np.all(np.isfinite(vehicle.max_torque_Nm))):
        raise ScenarioError("actuators.saturation: the vehicle has no finite max_force_N / "
                            "max_torque_Nm; give them in [vehicle]")
    if stop_radius < r_min and not allow_inside:
        raise ScenarioError(
            f"simulation.stop_radius_m: {stop_radius:g} m is inside R_min = {r_min:.6g} m of "
            f"condition {condition} for this vehicle and V_d, where the theorems do not hold; "
            "use a larger radius, or set simulation.allow_inside_r_min = true to accept it")
    plant = read_plant_section(top.sub("plant"), _Section(data.get("actuators", {}), "actuators"),
                               vs, mode, realism, base_dir)
    top.finish()

    sc = Scenario(
        name=name, description=description, vehicle=vehicle, law_vehicle=vehicle, array=array,
        gains=gains, target_ned=target, position0_ned=p0, euler0=euler0, velocity0_body=v0,
        rate0_body=w0, free_direction0=d20, current_ned=current_ned, current=current,
        current_mode=current_mode,
        k_obs=k_obs, current_estimate0_body=vc_hat0, mode=mode, dt=dt,
        control_period=control_period, t_max=t_max, stop_radius=stop_radius, r_min=r_min,
        log_every=log_every, realism=realism, random=random_spec, source=data,
        base_dir=str(Path(base_dir).absolute()),
        estimate_rate=estimate_rate,
        stop_confirmations=stop_confirmations, plant=plant, law=law, baseline=baseline,
    )
    from .checks import check_scenario  # the load-time checks of the whole scenario

    check_scenario(sc)
    _check_perturbed_plant(sc)
    return sc


def _check_perturbed_plant(sc):
    """The step check (checks.check_steps) on the plant the runs fly: the vehicle times the
    fixed uncertainty factors, or, for a drawn fraction f, its fastest corner (M and J times
    1 - f, the damping times 1 + f)."""
    from .checks import check_steps

    r = sc.realism
    if r.fixed_factors:
        f = r.fixed_factors
        field = "uncertainty.mass_factors (with the other factors)"
        factors = (f["mass_factors"], f["inertia_factors"], f["linear_damping_factors"],
                   f["quadratic_damping_factors"])
    elif r.uncertainty > 0:
        u = r.uncertainty
        field = f"uncertainty.fraction = {u:g} (M and J times {1 - u:g}, damping times {1 + u:g})"
        factors = ([1 - u] * 3, [1 - u] * 3, [1 + u] * 6, [1 + u] * 6)
    else:
        return
    try:
        plant = sc.vehicle.perturbed(*factors)
    except ParameterError as exc:
        raise ScenarioError(f"{field}: the perturbed vehicle is not valid: {exc}") from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the nominal plant's warnings are already given
        try:
            check_steps(dataclasses.replace(sc, vehicle=plant))
        except ScenarioError as exc:
            raise ScenarioError(f"{field}: the perturbed plant is too fast for the step: "
                                f"{exc}") from None


# ---------------------------------------------------------------- the run's own record

RECORD_NAME = "scenario.toml"


def _toml_key(k):
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ("nan" if v != v else "inf" if v == float("inf") else "-inf"
                if v == -float("inf") else repr(v))  # repr: the double itself, round trip
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # its escapes are TOML's basic string's
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def toml_text(data, header=()):
    """``data`` (a parsed TOML document) written back as TOML that ``tomllib`` reads to the
    same dict: every number as its shortest round-trip repr, tables as [a.b] headers."""
    lines = [f"# {h}" if h else "#" for h in header]

    def table(path, d):
        plain = [(k, v) for k, v in d.items() if not isinstance(v, dict)]
        subs = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        if path and (plain or not subs):
            lines.extend(["", "[" + ".".join(_toml_key(k) for k in path) + "]"])
        lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in plain)
        for k, v in subs:
            table(path + [k], v)

    table([], data)
    return "\n".join(lines).lstrip("\n") + "\n"


def scenario_record(sc, seed, version, rebuild=None):
    """What a run directory keeps of its scenario so that it rebuilds the run: (the text of
    scenario.toml, {file name: bytes} of the files it names, copied beside it). The text is
    the scenario as given (``sc.source``) with its name, every file it names pointing at its
    copy, and in comments every other key of the field table with its default; the header
    gives the seed and the package version: `usbl-homing run scenario.toml --seed S` in that
    directory, with that version, writes the same run.csv (tests/test_run_record.py).
    ``rebuild``: the header's lines on how to rebuild (a campaign's say it its way)."""
    import copy

    data = copy.deepcopy(sc.source)
    data["name"] = sc.name
    files = {}
    veh = data.get("vehicle")
    if isinstance(veh, dict) and isinstance(veh.get("file"), str):
        path = Path(sc.base_dir) / veh["file"]
        name = path.name if path.name != RECORD_NAME else f"vehicle-{path.name}"
        files[name] = path.read_bytes()
        veh["file"] = name
    rebuild = rebuild or [f"Rebuild the run: usbl-homing run {RECORD_NAME} --seed {seed} "
                          "--out DIR",
                          "(the same run.csv, byte for byte, with this version on the same "
                          "machine)."]
    header = [f"The scenario of this run, written by usbl-homing {version}: seed {seed}.",
              *rebuild]
    text = toml_text(data, header)
    given = {f"{sec}.{k}" for sec, d in data.items() if isinstance(d, dict) for k in d}
    defaults = [f for f in FIELDS if "." in f.key and f.key not in given
                and f.default is not REQUIRED and f.default is not None and sc.mode in f.modes]
    if defaults:
        text += ("\n# Every other key of this version's field table, at its default (not "
                 "given above):\n" + "".join(
                     f"# {f.key} = {_toml_value(np.asarray(f.default).tolist() if isinstance(f.default, np.ndarray) else f.default)}\n"
                     for f in defaults))
    return text, files
