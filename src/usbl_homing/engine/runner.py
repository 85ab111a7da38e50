"""Run a scenario: build the compiled loop's inputs, run it, wrap the log in a Trajectory."""

import dataclasses
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..control.baselines import LAWS, default_baseline_gains
from ..control.homing import gain_arrays, guard_current, initial_free_direction, reference_velocity
from ..core.geometry import matTvec, quat_normalize, rotmat_from_euler_zyx, rotmat_to_quat
from .lanes import LANES, advance_lanes, lane_state, new_batch
from .simulation import (BELIEVED_INSIDE, C_STATUS, C_STEP, COLUMNS, CURRENT_MODES,
                         ESTIMATE_RATES, MODES, N_STATE, NOT_FINITE, RUNNING, SAMPLED, TIME_OUT,
                         LoopConfig, RunState, advance_continuous, current_at, current_pieces,
                         VEHICLE_FIELDS, kernel_records, new_run_state, records_of, write_row)
from ..checks import check_start, free_direction
from ..control.step import FREE_GIVEN, FREE_LEVEL, FREE_MINIMAL
from ..core.layouts import XV_D2, XV_E, XV_VC
from ..model.plant_full import loop_arrays
from ..scenario import POLAR_START, CurrentWarning, ScenarioError
from ..sensing.sensors import (M_EFFORT, M_GOOD_REJECTED, M_OUTLIERS, M_OUTLIERS_REJECTED, M_PATH,
                               M_PEAK, M_DROPPED, M_PINGS, M_RECEIVED, M_REJECTED, M_SAT, M_SAT_ANY,
                               M_T_REACH, M_USED, SensorConfig, direction_covariance)
from ..model.usbl import ReceiverArray, estimate_position, measure


def sensor_config(sc):
    """The kernel's SensorConfig from a scenario's Realism."""
    r = sc.realism
    v = sc.vehicle
    max_tau = np.concatenate([[v.max_force_N], v.max_torque_Nm]).astype(float)
    ping_steps = 0 if r.ping_period is None else int(round(r.ping_period / sc.dt))
    f = float
    return SensorConfig(
        noisy=bool(r.range_time_sigma > 0 or r.toa_sigma > 0),
        dvl_sigma=f(r.dvl_sigma), roll_pitch_sigma=f(r.roll_pitch_sigma),
        yaw_sigma=f(r.yaw_sigma), gyro_sigma=f(r.gyro_sigma), use_accel=bool(r.use_accel),
        accel_sigma=f(r.accel_sigma), range_time_sigma=f(r.range_time_sigma),
        toa_sigma=f(r.toa_sigma), ping_steps=int(ping_steps), latency=bool(r.latency),
        p_drop=f(r.dropout_probability), p_drop_per_m=f(r.dropout_per_km) / 1000.0,
        p_outlier=f(r.outlier_probability), outlier_m=f(r.outlier_magnitude),
        gate=r.gate == "innovation", gate_sigmas=f(r.gate_sigmas), gate_floor_m=f(r.gate_floor),
        gate_max_rejections=int(r.gate_max_rejections),
        dir_cov=direction_covariance(sc.array, f(r.toa_sigma)), saturate=bool(r.saturation),
        max_tau=max_tau)


def true_array(sc):
    """The array the physics uses: receivers turned by the mounting misalignment, the true
    sound speed (assumed + error)."""
    r = sc.realism
    mis = np.zeros(3) if r.misalignment is None else r.misalignment
    Rm = _plain(rotmat_from_euler_zyx)(np.asarray(mis, float))
    return ReceiverArray(sc.array.receivers_m @ Rm.T, sc.array.mount_m,
                         sc.array.sound_speed_mps + r.sound_speed_error,
                         sc.array.measurement_model)


def plant_vehicle(sc, rng):
    """The vehicle the plant uses: the nominal one, or perturbed (uncertainty.fraction: each
    diagonal entry of M and J and each damping coefficient times an independent factor drawn
    uniformly in [1 - f, 1 + f]; or the fixed factors given)."""
    r = sc.realism
    if r.fixed_factors:
        f = r.fixed_factors
        return sc.vehicle.perturbed(f["mass_factors"], f["inertia_factors"],
                                    f["linear_damping_factors"], f["quadratic_damping_factors"])
    if r.uncertainty > 0:
        u = r.uncertainty
        draw = rng.uniform(1.0 - u, 1.0 + u, 18)
        return sc.vehicle.perturbed(draw[0:3], draw[3:6], draw[6:12], draw[12:18])
    return sc.vehicle


FREE_MODES = {"level": FREE_LEVEL, "minimal-rotation": FREE_MINIMAL}


def loop_config(sc, rng=None, current_table=None, vehicle=None):
    """The compiled loop's inputs. ``current_table``: the current's samples [t, v_n, v_e, v_d]
    (``CurrentModel.table``; drawn from ``rng`` when not given), interpolated as the scenario
    says into ``simulation.current_pieces``."""
    n_steps = int(np.ceil(sc.t_max / sc.dt - 1e-9))
    if current_table is None:
        current_table = sc.current.table(sc.t_max, rng)
    veh = sc.vehicle if vehicle is None else vehicle
    return LoopConfig(
        target=np.asarray(sc.target_ned, float),
        current_table=current_pieces(current_table, sc.current.interpolation),
        current_mode=CURRENT_MODES[sc.current_mode],
        estimate_rate=ESTIMATE_RATES[sc.estimate_rate], k_obs=float(sc.k_obs),
        gains=gain_arrays(sc.gains), veh_plant=veh.arrays(),
        veh_law=sc.law_vehicle.arrays(), usbl=sc.array.arrays(),
        usbl_true=true_array(sc).arrays(), sensors=sensor_config(sc), mode=MODES[sc.mode],
        dt=float(sc.dt), control_steps=int(sc.control_steps), n_steps=n_steps,
        stop_radius=float(sc.stop_radius), log_every=int(sc.log_every),
        stop_confirmations=int(sc.stop_confirmations),
        **dict(zip(("plant_model", "full", "act"), loop_arrays(getattr(sc, "plant", None)))),
        law=LAWS[sc.law], baseline=sc.baseline or default_baseline_gains(),
        vc0=np.asarray(sc.current_estimate0_body, float).copy(),
        free_mode=FREE_MODES.get(sc.free_direction0, FREE_GIVEN)
        if isinstance(sc.free_direction0, str) else FREE_GIVEN,
        d20=np.zeros(3) if isinstance(sc.free_direction0, str)
        else np.asarray(sc.free_direction0, float).copy(),
    )


_PLAIN = {}
_PLAIN_LOCK = threading.RLock()  # campaign threads set runs up concurrently


def _plain(f):
    """The plain-Python version of a compiled function, calling the plain versions of the
    compiled functions it calls (as NUMBA_DISABLE_JIT=1 runs them): for the once-per-run
    set-up, which would otherwise compile a dozen small functions with their Python wrappers
    in a fresh environment (about 1.5 s of the first run) to save microseconds. The same
    code, so the same IEEE arithmetic in the same order."""
    import types

    from numba.core.registry import CPUDispatcher

    if not isinstance(f, CPUDispatcher):
        return f
    with _PLAIN_LOCK:  # a version is published whole (its globals filled) to other threads
        if f in _PLAIN:
            return _PLAIN[f]
        py = f.py_func
        glb = {}
        plain = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__,
                                   py.__closure__)
        _PLAIN[f] = plain  # before its globals: a function may call itself
        for name, value in py.__globals__.items():
            if isinstance(value, CPUDispatcher):
                value = _plain(value)
            elif isinstance(value, types.ModuleType) and value.__name__.startswith("usbl_homing."):
                value = _PlainModule(value)
            glb[name] = value
        return plain


class _PlainModule:
    """A module of ours whose compiled functions are seen through ``_plain``."""

    def __init__(self, module):
        self._module = module

    def __getattr__(self, name):
        return _plain(getattr(self._module, name))


def initial_state(sc, cfg=None):
    """Closed-loop state at t0: plant, d20 (after eq. 7), observer ê(0) = e(0), v̂_c(0)."""
    cfg = cfg or loop_config(sc)
    # Setup runs once per run: the plain-Python versions spare compiling what only it uses.
    R0 = _plain(rotmat_from_euler_zyx)(np.asarray(sc.euler0, float))
    X = np.zeros(N_STATE)
    X[0:3] = sc.position0_ned
    X[3:7] = _plain(quat_normalize)(_plain(rotmat_to_quat)(R0))
    X[7:10] = sc.velocity0_body
    X[10:13] = sc.rate0_body
    e_true = _plain(matTvec)(R0, cfg.target - X[0:3])
    delta, rho_a = _plain(measure)(e_true, cfg.usbl)
    e, d, rho = _plain(estimate_position)(delta, rho_a, cfg.usbl)
    # R_e's first column at t0: v_r^O / V_d (= d without a current), eqs. (6), (20).
    Vd = sc.gains.desired_speed
    if sc.current_mode == "known":  # used as given inside the law's domain (App. G)
        v_c0 = R0.T @ _plain(current_at)(0.0, cfg.current_table)[0]
        if np.linalg.norm(v_c0) >= Vd:
            v_c0 = _plain(guard_current)(v_c0, np.zeros(3), Vd, sc.gains.current_limit)[0]
    elif sc.current_mode == "observer":  # an estimate: guarded
        v_c0 = np.asarray(sc.current_estimate0_body, float)
        v_c0 = _plain(guard_current)(v_c0, np.zeros(3), Vd, sc.gains.current_limit)[0]
    else:
        v_c0 = np.zeros(3)
    r1 = _plain(reference_velocity)(d, v_c0, Vd)[0] / Vd
    if isinstance(sc.free_direction0, str):
        d2 = _plain(initial_free_direction)(r1, R0, sc.free_direction0 == "level")
    else:  # checked against r1, the vector R_e is built on, and made orthogonal to it
        d2, refusal = free_direction(sc.free_direction0, r1)
        if refusal:
            raise ScenarioError(refusal)
    X[XV_D2:XV_D2 + 3] = d2
    X[XV_E:XV_E + 3] = e
    X[XV_VC:XV_VC + 3] = sc.current_estimate0_body
    return X


# A run's verdict, judged on the truth (the stop rule itself is the vehicle's belief).
STATUSES = ("arrived", "stopped-short", "timeout", "diverged", "interrupted")
# A campaign row's: a run's, or "invalid" (a run whose draws could not be set up).
ROW_STATUSES = STATUSES + ("invalid",)
STOPPED = ("arrived", "stopped-short")  # the vehicle believed it was inside the stop radius
EXIT_CODES = {"arrived": 0, "stopped-short": 1, "timeout": 1, "diverged": 3, "interrupted": 130}


def verdict(end, true_range, stop_radius):
    """The one verdict (a status of STATUSES) from how a run ended - ``end``: what the
    vehicle saw, simulation.BELIEVED_INSIDE, TIME_OUT, NOT_FINITE, or RUNNING when it was
    interrupted - and the true range at the end: believed inside is "arrived" when truly
    inside the stop radius, else "stopped-short". The simulator and the Gymnasium env use it."""
    if end == RUNNING:
        return "interrupted"
    if end == NOT_FINITE:
        return "diverged"
    if end == TIME_OUT:
        return "timeout"
    return "arrived" if true_range <= stop_radius else "stopped-short"


STATUS_TEXT = {
    "arrived": "believed inside the stop radius and truly inside",
    "stopped-short": "believed inside the stop radius but truly outside",
    "timeout": "t_max elapsed",
    "diverged": "the state became non-finite",
    "interrupted": "interrupted before the end",
}


@dataclass
class Trajectory:
    """A run's log (one array per column of ``COLUMNS``) and how it ended: ``end`` is what
    the kernel saw (simulation.BELIEVED_INSIDE, TIME_OUT, NOT_FINITE, or RUNNING when the
    run was interrupted); ``status_name`` is the verdict on the true position."""

    scenario: str
    data: np.ndarray  # rows x len(COLUMNS)
    end: int
    steps: int
    wall_time_s: float
    stop_radius_m: float
    r_min_m: float
    final_state: np.ndarray = field(repr=False)
    target_ned: np.ndarray = field(default=None, repr=False)
    current_mode: str = "none"
    metrics: np.ndarray = field(default=None, repr=False)
    seed: int = 0
    plant_vehicle: object = field(default=None, repr=False)
    drawn: dict = field(default_factory=dict, repr=False)  # what [random] drew for this run
    input_limits: np.ndarray = field(default=None, repr=False)  # [N, N m x3] when saturating

    @property
    def true_range(self):
        """|target - p| at the end (m): the truth, which the vehicle does not see."""
        with np.errstate(all="ignore"):  # a diverged state gives inf or nan, reported as null
            return float(np.linalg.norm(self.target_ned - self.final_state[0:3]))

    @property
    def status_name(self):
        return verdict(self.end, self.true_range, self.stop_radius_m)

    @property
    def reached(self):
        """True exactly when the vehicle truly ended inside the stop radius."""
        return self.status_name == "arrived"

    @property
    def exit_code(self):
        return EXIT_CODES[self.status_name]

    @property
    def message(self):
        return STATUS_TEXT[self.status_name]

    def __getitem__(self, name):
        return self.data[:, COLUMNS.index(name)]

    def columns(self, *names):
        return np.column_stack([self[n] for n in names])

    def to_pandas(self):
        """The log as a ``pandas.DataFrame``, one column per name of ``COLUMNS``, indexed by
        ``t`` (s). Needs the optional extra: ``pip install 'usbl-homing[pandas]'``."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Trajectory.to_pandas needs pandas: pip install "
                              "'usbl-homing[pandas]'") from None
        return pd.DataFrame(self.data, columns=list(COLUMNS)).set_index("t", drop=False)

    def summary(self):
        """Everything a run is judged by (SI units). ``status`` is judged on the true final
        range; ``final_range_m`` is what the vehicle believed (its last fix or prediction).
        Fix counts are of USBL fixes: pings sent, dropped, received, used by the law,
        rejected by the gate. Non-finite numbers are None (strict JSON)."""
        m = self.metrics
        status = self.status_name
        true_range = self.true_range
        channels = ("tau_u", "tau_p", "tau_q", "tau_r")
        believed_inside = self.end == BELIEVED_INSIDE
        return finite_or_none({
            "scenario": self.scenario,
            "seed": int(self.seed),
            "status": status,
            "reached": status == "arrived",
            "message": self.message,
            "t_final": float(self["t"][-1]),
            "time_to_reach_s": float(m[M_T_REACH]) if status == "arrived" else None,
            "believed_arrival_s": float(m[M_T_REACH]) if believed_inside else None,
            "miss_m": true_range - self.stop_radius_m if status == "stopped-short" else None,
            "diverged_at_s": float(self["t"][-1]) if status == "diverged" else None,
            "final_range_m": float(self["rho"][-1]),
            "final_true_range_m": true_range,
            "stop_radius_m": float(self.stop_radius_m),
            "r_min_m": float(self.r_min_m),
            "path_length_m": float(m[M_PATH]),
            "control_effort": {c: float(m[M_EFFORT + i]) for i, c in enumerate(channels)},
            "peak_input": {c: float(m[M_PEAK + i]) for i, c in enumerate(channels)},
            "saturation_time_s": {**{c: float(m[M_SAT + i]) for i, c in enumerate(channels)},
                                  "any": float(m[M_SAT_ANY])},
            "usbl_fixes": {"pings": int(m[M_PINGS]), "dropped": int(m[M_DROPPED]),
                           "received": int(m[M_RECEIVED]), "used": int(m[M_USED]),
                           "rejected": int(m[M_REJECTED]), "outliers_injected": int(m[M_OUTLIERS]),
                           "outliers_rejected": int(m[M_OUTLIERS_REJECTED]),
                           "good_rejected": int(m[M_GOOD_REJECTED])},
            "steps": int(self.steps),
            "wall_time_s": float(self.wall_time_s),
        })


def template_summary():
    """The summary of an empty run: its keys, in order (campaign.csv's header)."""
    from ..sensing.sensors import N_METRICS

    t = Trajectory(scenario="", data=np.zeros((1, len(COLUMNS))), end=TIME_OUT, steps=0,
                   wall_time_s=0.0, stop_radius_m=1.0, r_min_m=1.0,
                   final_state=np.zeros(N_STATE), target_ned=np.ones(3),
                   metrics=np.zeros(N_METRICS))
    return t.summary()


def finite_or_none(value):
    """A copy of nested dicts/lists with every non-finite float replaced by None, so that
    ``json.dumps(..., allow_nan=False)`` writes strict JSON."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def draw_random(sc, rng):
    """The scenario with the values its [random] table asks for drawn from ``rng`` (in the
    order of RANDOM_KEYS), and a dict of what was drawn."""
    drawn = {}
    for key, dist in sc.random.items():
        drawn[key] = np.atleast_1d(dist.draw(rng)).astype(float)
    if not drawn:
        return sc, drawn
    ch = {}
    if "initial_position_ned_m" in drawn:
        ch["position0_ned"] = drawn["initial_position_ned_m"]
    if "initial_euler_deg" in drawn:
        ch["euler0"] = np.deg2rad(drawn["initial_euler_deg"])
    if "initial_velocity_body_mps" in drawn:
        ch["velocity0_body"] = drawn["initial_velocity_body_mps"]
    if "initial_angular_velocity_body_radps" in drawn:
        ch["rate0_body"] = drawn["initial_angular_velocity_body_radps"]
    if "target_position_ned_m" in drawn:
        ch["target_ned"] = drawn["target_position_ned_m"]
    if any(k in drawn for k in POLAR_START):
        ch["position0_ned"] = polar_start(ch.get("target_ned", sc.target_ned),
                                          sc.position0_ned, drawn)
    if "current_speed_mps" in drawn or "current_direction_deg" in drawn:
        vc = sc.current.mean_ned
        speed = drawn.get("current_speed_mps", [np.hypot(vc[0], vc[1])])[0]
        az = np.deg2rad(drawn.get("current_direction_deg",
                                  [np.rad2deg(np.arctan2(vc[1], vc[0]))])[0])
        # the horizontal current is drawn; its vertical component is kept (documented)
        vc = np.array([speed * np.cos(az), speed * np.sin(az), vc[2]])
        ch["current_ned"] = vc
        ch["current"] = dataclasses.replace(sc.current, mean_ned=vc)
    out = dataclasses.replace(sc, **ch)
    check_start(out, float(np.linalg.norm(out.target_ned - out.position0_ned)), drawn=True)
    return out, drawn


def polar_start(target, position0, drawn):
    """initial = target + r [cos e cos b, cos e sin b, -sin e] (NED): range r, bearing b from
    the target (clockwise from north), elevation e above it; what is not drawn is taken from
    the scenario's own start."""
    rel = np.asarray(position0, float) - np.asarray(target, float)
    r0 = np.linalg.norm(rel)
    b0 = np.rad2deg(np.arctan2(rel[1], rel[0]))
    e0 = np.rad2deg(np.arcsin(np.clip(-rel[2] / r0, -1.0, 1.0))) if r0 > 0 else 0.0
    r = drawn.get("start_range_m", [r0])[0]
    b = np.deg2rad(drawn.get("start_bearing_deg", [b0])[0])
    e = np.deg2rad(drawn.get("start_elevation_deg", [e0])[0])
    return np.asarray(target, float) + r * np.array([np.cos(e) * np.cos(b),
                                                     np.cos(e) * np.sin(b), -np.sin(e)])


class StopOnSignals:
    """While active (and in the main thread), the given signals only ask to stop: the first
    sets the flag (``is_set()``), which the slice and campaign loops check between slices or
    runs, so nothing is lost and no KeyboardInterrupt lands inside a lock; a second one also
    sets ``abort`` (a campaign then stops its runs in flight). Otherwise a no-op."""

    def __init__(self, signals=(signal.SIGINT,), active=True):
        self.active = active and threading.current_thread() is threading.main_thread()
        self.signals = signals
        self._event = threading.Event()
        self.abort = threading.Event()
        self._old = {}

    def _handler(self, signum, frame):
        if self._event.is_set():
            self.abort.set()
        self._event.set()

    def is_set(self):
        return self._event.is_set()

    def set(self):
        self._event.set()

    def __enter__(self):
        if self.active:
            for sig in self.signals:
                self._old[sig] = signal.getsignal(sig)
                signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


SLICE_WALL_S = 0.2  # target wall time of one slice of the compiled loop (Ctrl-C latency)
FIRST_SLICE_STEPS = 4096


def simulate(sc, seed=0, log_every=None, interruptible=False, stop=None):
    """Run a validated Scenario until the vehicle believes it is inside the stop radius, or
    to t_max; the returned Trajectory's ``status_name`` is judged on the truth. The loop is
    compiled (paper-1: well under a second once compiled), so it suits sweeps in a notebook.

    ``sc``: a ``Scenario`` from ``scenario.load_scenario(name_or_path)`` (change fields with
    ``dataclasses.replace``). Everything random in the run (the [random] draws, a
    Gauss-Markov current, the drawn parameters, every noise sample) comes from one generator
    seeded by ``seed``, in that order; the same seed gives the same run. ``log_every``
    overrides the scenario's logging decimation (plant steps per row).
    The compiled loop runs in slices of about SLICE_WALL_S of wall time; with
    ``interruptible`` (main thread only), Ctrl-C ends the run at the end of the slice and
    returns what was done, with status "interrupted"; otherwise Ctrl-C acts as usual.
    ``stop``: a threading.Event that, once set, does the same from another thread.
    Many runs at once: ``simulate_batch`` (the same runs, bit for bit).

    Returns a ``Trajectory``: ``traj["x"]`` (any name of ``simulation.COLUMNS``),
    ``traj.columns(...)``, ``traj.summary()`` (the metrics of summary.json),
    ``traj.status_name``, ``traj.to_pandas()``, ``traj.final_state``. Example::

        from usbl_homing.scenario import load_scenario
        from usbl_homing.runner import simulate
        traj = simulate(load_scenario("paper-1"))
        print(traj.status_name, traj.summary()["time_to_reach_s"], traj["rho"][-1])
    """
    return simulate_batch(sc, [seed], None if log_every is None else [log_every],
                          interruptible=interruptible, stop=stop, stacklevel=3)[0]


@dataclass
class PreparedRun:
    """One run set up for the compiled loop: the scenario with its draws, what was drawn,
    its generator (positioned after the draws), its loop inputs and its state at t0."""
    sc: object
    seed: int
    drawn: dict
    rng: np.random.Generator
    cfg: LoopConfig
    state: RunState
    vehicle: object


def prepare_run(sc, seed, log_every=None, shared=None, stacklevel=2):
    """Draw run ``seed``'s random values (in the order of ``simulate``) and build its loop
    inputs. ``shared``: the LoopConfig of another run of the same scenario, whose fields
    every run shares (only the target, the current and the plant vehicle are per run)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    sc, drawn = draw_random(sc, rng)
    if log_every is not None:
        sc = dataclasses.replace(sc, log_every=int(log_every))
    table = sc.current.table(sc.t_max, rng)  # draws in a fixed order: current, parameters,
    veh = plant_vehicle(sc, rng)  # then the sensor noise inside the loop
    if shared is None:
        cfg = loop_config(sc, current_table=table, vehicle=veh)
    else:
        cfg = shared._replace(target=np.asarray(sc.target_ned, float),
                              current_table=current_pieces(table, sc.current.interpolation),
                              veh_plant=veh.arrays(), log_every=int(sc.log_every))
    if sc.current.model == "gauss-markov":
        text = sc.current.speed_warning(sc.gains.desired_speed, cfg.current_table)
        if text:
            warnings.warn(text, CurrentWarning, stacklevel=stacklevel + 1)
    st = new_run_state(initial_state(sc, cfg), np.array([1.0, 0.0, 0.0, 0.0]))
    return PreparedRun(sc=sc, seed=seed, drawn=drawn, rng=rng, cfg=cfg, state=st, vehicle=veh)


def _log_capacity(cfg):
    """Rows a run's log may need (bounded at load by checks.check_log_size): pages a run never
    writes are never touched, so the memory used is the log's own size."""
    return cfg.n_steps // cfg.log_every + 3


def _slices(advance_slice, flag, stop):
    """Call ``advance_slice(step_end)`` (it returns the step reached and whether the run or
    batch has ended) in slices of about SLICE_WALL_S of wall time, until it has ended or a
    stop is asked for."""
    slice_steps = FIRST_SLICE_STEPS
    step = 0
    while not flag.is_set() and not (stop is not None and stop.is_set()):
        begin = time.perf_counter()
        step, ended = advance_slice(step + slice_steps)
        if ended:
            return
        took = time.perf_counter() - begin
        # aim the next slice at SLICE_WALL_S, growing at most 8x at a time
        slice_steps = int(min(8 * slice_steps, max(FIRST_SLICE_STEPS,
                              slice_steps * SLICE_WALL_S / max(took, 1e-6))))


def _trajectory(p, st, data, wall):
    sc, cfg = p.sc, p.cfg
    return Trajectory(scenario=sc.name, data=data, end=int(st.counters[C_STATUS]),
                      steps=int(st.counters[C_STEP]), wall_time_s=wall,
                      stop_radius_m=sc.stop_radius, r_min_m=sc.r_min, final_state=st.X,
                      target_ned=np.array(sc.target_ned), current_mode=sc.current_mode,
                      metrics=st.metrics, seed=p.seed, plant_vehicle=p.vehicle,
                      drawn=p.drawn,
                      input_limits=cfg.sensors.max_tau.copy() if sc.realism.saturation
                      else None)


def simulate_batch(sc, seeds, log_every=None, interruptible=False, stop=None, stacklevel=2):
    """The runs ``seeds`` of scenario ``sc`` (``log_every``: one decimation per run, or
    None for the scenario's), as a list of Trajectories equal bit for bit to
    ``simulate(sc, seed)`` of each. In sampled mode up to ``lanes.LANES`` runs step together
    in one compiled call (lanes.py); in continuous mode they run one after the other.
    A Trajectory's ``wall_time_s`` is its share of the batch's wall time."""
    seeds = list(seeds)
    every = [None] * len(seeds) if log_every is None else list(log_every)
    runs = []
    for seed, k in zip(seeds, every):
        runs.append(prepare_run(sc, seed, k, shared=runs[0].cfg if runs else None,
                                stacklevel=stacklevel + 1))
    return run_prepared(runs, interruptible, stop)


def run_prepared(runs, interruptible=False, stop=None):
    """Run PreparedRuns of one scenario (``prepare_run``; each may carry its own log
    decimation): batches of up to LANES lanes in sampled mode, one after the other in
    continuous mode. Returns their Trajectories in order."""
    out = []
    if runs and runs[0].cfg.mode == SAMPLED:
        for i in range(0, len(runs), LANES):
            out += _run_lanes(runs[i:i + LANES], interruptible, stop)
        return out
    for p in runs:
        out.append(_run_continuous(p, interruptible, stop, time.perf_counter()))
    return out


def _run_continuous(p, interruptible, stop, start):
    cfg, st = p.cfg, p.state
    buf = np.empty((_log_capacity(cfg), len(COLUMNS)))
    rows = [0]

    def advance_slice(step_end):
        rows[0] += advance_continuous(st, cfg, buf[rows[0]:], step_end)
        return int(st.counters[C_STEP]), st.counters[C_STATUS] != RUNNING

    with StopOnSignals(active=interruptible) as flag:
        _slices(advance_slice, flag, stop)
    row = rows[0]
    if st.counters[C_STATUS] == RUNNING:  # interrupted: log the last instant too
        write_row(buf, row, int(st.counters[C_STEP]) * cfg.dt, st, cfg.target,
                  cfg.current_table, cfg.current_mode)
        row += 1
    return _trajectory(p, st, buf[:row], time.perf_counter() - start)


def _run_lanes(runs, interruptible, stop):
    from numba.typed import List

    start = time.perf_counter()
    cfg = runs[0].cfg
    caps = [_log_capacity(p.cfg) for p in runs]
    b = new_batch([p.state for p in runs], [p.cfg.target for p in runs],
                  [p.cfg.current_table for p in runs], [p.cfg.veh_plant.flat for p in runs],
                  [p.cfg.log_every for p in runs], caps)
    vehs = records_of([p.cfg.veh_plant for p in runs], VEHICLE_FIELDS)
    rngs = List([p.rng for p in runs])
    recs = kernel_records(cfg)
    buf = np.empty((int(sum(caps)), len(COLUMNS)))

    def advance_slice(step_end):
        advance_lanes(b, cfg, recs, vehs, rngs, buf, step_end)
        return int(b.counters[b.slot_lane[0], C_STEP]), b.n_running[0] == 0

    with StopOnSignals(active=interruptible) as flag:
        _slices(advance_slice, flag, stop)
    wall = (time.perf_counter() - start) / len(runs)
    out = []
    for lane, p in enumerate(runs):
        st = lane_state(b, lane)
        row = int(b.log_at[lane] + b.log_rows[lane])
        if st.counters[C_STATUS] == RUNNING:  # interrupted: log the last instant too
            write_row(buf, row, int(st.counters[C_STEP]) * cfg.dt, st, p.cfg.target,
                      p.cfg.current_table, cfg.current_mode)
            row += 1
        # each run's own arrays (not views of the batch), as a run of its own has
        st = RunState(*(np.array(a) for a in st))
        out.append(_trajectory(p, st, buf[b.log_at[lane]:row], wall))
    return out


__all__ = ["simulate", "simulate_batch", "prepare_run", "run_prepared", "Trajectory",
           "loop_config", "initial_state", "draw_random",
           "STATUSES", "EXIT_CODES", "verdict"]
