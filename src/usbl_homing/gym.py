"""A Gymnasium environment of USBL homing, and the paper's law as its baseline policy.

``HomingEnv(scenario)`` (registered as ``usbl-homing/Homing-v0`` when this module is
imported; needs the extra ``[gym]``) steps the simulator's own plant (RK4 of eqs. 2/17,
``simulation.rk4_plant_inplace``) and sensors (``sensors.onboard_measurements``, the USBL
link of ``simulation.ping``/``deliver``, in the simulator's order of random draws) over one
control period per ``step``. Spaces, reward and termination: see ``HomingEnv``.
"""

import dataclasses

import gymnasium
import numpy as np
from gymnasium import spaces

from .controller import HomingController, Measurement
from .checks import check_steps
from .control.step import stop_count
from .core.geometry import rotmat_to_quat
from .core.layouts import L_E_FIX, L_HAVE_FIX, L_PENDING, L_RHO_PING, L_T_ARRIVAL, L_T_FIX
from .engine.runner import STATUSES, draw_random, initial_state, loop_config, plant_vehicle, verdict
from .scenario import FIELD, Scenario, ScenarioError, check_control_period, load_scenario
from .sensing.sensors import M_RECEIVED, N_LINK, N_METRICS, onboard_measurements
from .engine.simulation import (BELIEVED_INSIDE, NOT_FINITE, TIME_OUT, current_derivatives,
                                current_step_mean, deliver, ping, rk4_plant_inplace)
from .model.vehicle import N_PLANT

ENV_ID = "usbl-homing/Homing-v0"
STATUSES = tuple(st for st in STATUSES if st != "interrupted")  # runner's, as an episode ends


# The fix's default bound: the farthest a legal start is from a legal target (both in the
# loader's box of initial.position_ned_m and target.position_ned_m), m.
MAX_RANGE_M = float(np.sqrt(3.0) * (FIELD["target.position_ned_m"].high
                                    - FIELD["initial.position_ned_m"].low))
START_KEYS = ("initial_position_ned_m", "target_position_ned_m", "start_range_m")


def _nonnegative(name, value):
    """An argument that must be a finite number >= 0: a ValueError naming it otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r:.80}")
    try:
        x = float(value)
    except OverflowError:  # an int beyond float range
        x = float("inf")
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"{name}: must be a finite number >= 0, got {x:g}")
    return x


def _with_control_period(sc, control_period_s):
    """``sc`` in sampled mode at ``control_period_s``, through the loader's checks of a
    control period: its field's range, a whole multiple of dt (and the ping period a whole
    multiple of it), and the sampled loop's stability limits (checks.check_steps)."""
    period = check_control_period(control_period_s, sc.dt, "control_period_s")
    ping = sc.realism.ping_period
    if ping is not None:
        ratio = ping / period
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ScenarioError(f"control_period_s: the scenario's usbl.ping_period_s = "
                                f"{ping:g} s must be a whole multiple of it, got {period:g} s")
    sc = dataclasses.replace(sc, mode="sampled", control_period=period)
    try:
        check_steps(sc)
    except ScenarioError as exc:
        raise ScenarioError(f"control_period_s: {str(exc).split(': ', 1)[1]}") from None
    return sc


def _check_start_range(sc, max_range, drawn=False):
    """The start's range within the fix's bound, so the first fix is an observation."""
    start = float(np.linalg.norm(np.asarray(sc.target_ned) - np.asarray(sc.position0_ned)))
    if start > max_range:
        what = "the drawn start" if drawn else "the scenario's start"
        raise ValueError(f"max_range_m: {what} is {start:.6g} m from the target, beyond "
                         f"max_range_m = {max_range:g} m (the first fix would leave the "
                         f"observation space); give max_range_m >= {start:.6g} or leave it "
                         "out")


class HomingEnv(gymnasium.Env):
    """Home an underactuated AUV on a transponder from what its sensors give.

    ``scenario``: a preset name, a TOML path or a ``Scenario`` in sampled mode (one env step
    = its control period), or any with ``control_period_s`` given (the env then steps at that
    period). Episodes draw the scenario's ``[random]`` table, its current and parameter
    uncertainty from ``SeedSequence(seed)`` exactly as ``runner.simulate(sc, seed)`` does.

    Observation (a Dict, float64, body frame FRD, SI units):
      - ``usbl_fix_m`` (3,), in [-max_range_m, max_range_m]: the USBL fix e of eq. (24)
        about the body origin, when one arrived this period; zeros otherwise (default
        max_range_m: MAX_RANGE_M = 3.46e7 m, the farthest a legal start is from a legal
        target; a start beyond a given max_range_m is refused, at construction or reset);
      - ``usbl_fix_fresh``: Discrete(2), 1 when ``usbl_fix_m`` is a fix of this period;
      - ``usbl_fix_age_s`` (1,), in [0, t_max]: how long ago it was taken (acoustic latency);
      - ``velocity_water_mps`` (3,), in [-20, 20]: DVL water-track velocity v_r;
      - ``angular_velocity_radps`` (3,), in [-10, 10]: gyro ω;
      - ``attitude_quat`` (4,), in [-1, 1]: AHRS body-to-NED quaternion [w, x, y, z];
      - ``current_ned_mps`` (3,), in [-20, 20], ``current_rate_ned_mps2`` and
        ``current_accel_ned_mps3`` (3,), in [-10, 10]: the current and its first two rates
        (NED), only when the scenario's law is told the current (``controller.current =
        "known"``).
    Action: Box([-1, 1]^4): τ = action × [max_force_N, max_torque_Nm (3)] of the vehicle,
    [τ_u, τ_p, τ_q, τ_r]; an action outside the box is refused (ValueError).
    Reward per step: ``w_progress`` × (decrease of the true range, m) - ``w_effort`` ×
    Σ action² × period (s); on termination + ``w_arrival`` if arrived, - ``w_arrival`` if
    stopped short or diverged.
    Termination, as the simulator's verdicts: the vehicle believes it is inside the stop
    radius (the ranges of ``simulation.stop_confirmations`` consecutive fresh fixes below
    it; instants without a fix leave the count as it is): "arrived" if the true range is
    inside, else
    "stopped-short"; "diverged" when the state is non-finite or an observation leaves its
    bounds (that step's observation is then held inside the bounds, or zeros when
    non-finite: it is the episode's end, not a measurement). Truncation at t_max
    ("timeout"). ``info``: t, status (None while running),
    true_range_m, the plant state (13), the episode's seed and drawn values.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario="monte-carlo", control_period_s=None, max_range_m=None,
                 w_progress=1.0, w_effort=0.01, w_arrival=100.0):
        for name, w in (("w_progress", w_progress), ("w_effort", w_effort),
                        ("w_arrival", w_arrival)):
            _nonnegative(name, w)
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if control_period_s is not None:
            sc = _with_control_period(sc, control_period_s)
        elif sc.mode != "sampled":
            raise ValueError("scenario: simulation.mode must be 'sampled' (the env steps one "
                             "control period at a time), or give control_period_s")
        if sc.plant is not None and sc.plant.model != "reduced":
            raise ValueError("scenario: plant.model must be \"reduced\" (the env steps the "
                             "reduced plant; plant_full is not wired into it)")
        limits = np.concatenate([[sc.vehicle.max_force_N], sc.vehicle.max_torque_Nm])
        if not np.all(np.isfinite(limits)):
            raise ValueError("scenario: the vehicle needs finite max_force_N and "
                             "max_torque_Nm (the action is scaled to them)")
        if max_range_m is None:
            max_range_m = MAX_RANGE_M
        elif not _nonnegative("max_range_m", max_range_m) > 0:
            raise ValueError(f"max_range_m: must be > 0 m (the fix's bound), got {max_range_m}")
        self.max_range = float(max_range_m)
        if not any(k in sc.random for k in START_KEYS):
            _check_start_range(sc, self.max_range)
        self.scenario = sc
        self.max_tau = limits.astype(float)
        self.period = sc.control_steps * sc.dt
        self.weights = (float(w_progress), float(w_effort), float(w_arrival))
        box = lambda lim, n: spaces.Box(-lim, lim, (n,), np.float64)  # noqa: E731
        obs = {"usbl_fix_m": box(self.max_range, 3),
               "usbl_fix_fresh": spaces.Discrete(2),
               "usbl_fix_age_s": spaces.Box(0.0, float(sc.t_max), (1,), np.float64),
               "velocity_water_mps": box(20.0, 3),
               "angular_velocity_radps": box(10.0, 3),
               "attitude_quat": box(1.0, 4)}
        if sc.current_mode == "known":
            obs["current_ned_mps"] = box(20.0, 3)
            obs["current_rate_ned_mps2"] = box(10.0, 3)
            obs["current_accel_ned_mps3"] = box(10.0, 3)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float64)
        self._episode = None

    # -- episode -------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2 ** 63 - 1))
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        sc, drawn = draw_random(self.scenario, rng)  # the order of runner.simulate
        if drawn:
            _check_start_range(sc, self.max_range, drawn=True)
        table = sc.current.table(sc.t_max, rng)
        cfg = loop_config(sc, current_table=table, vehicle=plant_vehicle(sc, rng))
        self.sc, self.cfg, self.rng = sc, cfg, rng
        self.x = initial_state(sc, cfg)[0:N_PLANT].copy()
        self.link = np.zeros(N_LINK)
        self.metrics = np.zeros(N_METRICS)
        self.work = np.empty((5, N_PLANT))
        self.vc = np.empty(3)
        self.tau = np.zeros(4)
        self.step_index = 0
        self.ping_steps = cfg.sensors.ping_steps or cfg.control_steps
        self.status = None
        self.inside = 0  # consecutive fresh fixes inside the stop radius
        self.seed_used, self.drawn = seed, drawn
        self._episode = seed
        self._link_events()
        obs = self._observe()
        self.range_true = self._true_range()
        return obs, self._info()

    def _true_range(self):
        return float(np.linalg.norm(self.cfg.target - self.x[0:3]))

    def _link_events(self):
        """The USBL link at this plant step, as the simulator's sampled loop does it."""
        t = self.step_index * self.cfg.dt
        c, link = self.cfg, self.link
        times = np.empty(c.usbl_true.receivers.shape[0])  # scratch: times of arrival
        if link[L_PENDING] > 0.5 and t >= link[L_T_ARRIVAL]:
            deliver(t, self.x, link[L_RHO_PING], link, self.metrics, c.target, c.sensors, c.usbl,
                    c.usbl_true, self.rng, times)
        if self.step_index % self.ping_steps == 0:
            ping(t, self.x, link, self.metrics, c.target, c.sensors, c.usbl, c.usbl_true,
                 self.rng, times)

    def _observe(self):
        c, s = self.cfg, self.cfg.sensors
        t = self.step_index * c.dt
        v_r, omega, R_m, _ = onboard_measurements(self.x, self.tau, s, c.veh_plant, self.rng)
        noisy_attitude = s.roll_pitch_sigma > 0 or s.yaw_sigma > 0
        q = rotmat_to_quat(R_m) if noisy_attitude else self.x[3:7].copy()
        fix, fresh, age = np.zeros(3), 0, 0.0
        if self.link[L_HAVE_FIX] > 0.5:  # a fix arrived since the last instant
            self.link[L_HAVE_FIX] = 0.0
            self.metrics[M_RECEIVED] += 1
            fix = self.link[L_E_FIX:L_E_FIX + 3].copy()
            fresh, age = 1, t - self.link[L_T_FIX]
        obs = {"usbl_fix_m": fix, "usbl_fix_fresh": fresh,
               "usbl_fix_age_s": np.array([age]), "velocity_water_mps": v_r,
               "angular_velocity_radps": omega, "attitude_quat": q}
        if self.sc.current_mode == "known":
            cur, rate, accel = current_derivatives(t, c.current_table)
            obs["current_ned_mps"] = np.array(cur)
            obs["current_rate_ned_mps2"] = np.array(rate)
            obs["current_accel_ned_mps3"] = np.array(accel)
        return obs

    def _zero_observation(self):
        return {k: (0 if isinstance(sp, spaces.Discrete) else np.zeros(sp.shape))
                for k, sp in self.observation_space.spaces.items()}

    def _info(self):
        return {"t": self.step_index * self.cfg.dt, "status": self.status,
                "true_range_m": self._true_range(), "state": self.x.copy(),
                "seed": self.seed_used,
                "drawn": {k: np.array(v) for k, v in self.drawn.items()}}

    def step(self, action):
        if self._episode is None:
            raise RuntimeError("HomingEnv.step: call reset() first (it starts an episode)")
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            a = np.full(1, np.nan)
        if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
            raise ValueError(f"action: must be 4 finite numbers in [-1, 1], got "
                             f"{action!r:.80}")
        c = self.cfg
        self.tau = a * self.max_tau
        for _ in range(c.control_steps):  # zero-order hold over the control period
            current_step_mean(self.step_index * c.dt, c.dt, c.current_table, self.vc)
            rk4_plant_inplace(self.x, self.tau, c.dt, c.veh_plant, self.vc, self.work)
            self.step_index += 1
            self._link_events()
        w_progress, w_effort, w_arrival = self.weights
        finite = bool(np.all(np.isfinite(self.x)))
        obs = self._observe() if finite else self._zero_observation()
        rng_new = self._true_range() if finite else np.nan
        reward = -w_effort * float(a @ a) * self.period
        terminated = False
        if not finite or not self.observation_space.contains(obs):
            self.status, terminated = verdict(NOT_FINITE, np.nan, c.stop_radius), True
            reward -= w_arrival
            sp = self.observation_space.spaces  # the last observation, held in its bounds
            obs = {k: (np.clip(v, sp[k].low, sp[k].high) if isinstance(sp[k], spaces.Box)
                       else v) for k, v in obs.items()}
        else:
            reward += w_progress * (self.range_true - rng_new)
            self.range_true = rng_new
            # the vehicle's stop rule (control_step.stop_count): consecutive fresh fixes inside
            self.inside = int(stop_count(self.inside, bool(obs["usbl_fix_fresh"]),
                                         float(np.linalg.norm(obs["usbl_fix_m"])),
                                         c.stop_radius))
            if self.inside >= c.stop_confirmations:
                terminated = True
                self.status = verdict(BELIEVED_INSIDE, rng_new, c.stop_radius)
                reward += w_arrival if self.status == "arrived" else -w_arrival
        truncated = not terminated and self.step_index >= c.n_steps
        if truncated:
            self.status = verdict(TIME_OUT, rng_new, c.stop_radius)
        return obs, float(reward), terminated, truncated, self._info()


class LawPolicy:
    """The paper's law (eqs. 6-13 / 20-22, with the scenario's observer) as a policy for
    ``HomingEnv``: ``action = policy(observation)``; between fixes it runs on its own
    prediction, as on a vehicle. Its τ is clipped to the actuator limits (the action box).
    Call ``reset()`` at each new episode."""

    def __init__(self, env):
        env = getattr(env, "unwrapped", env)
        sc = env.scenario
        self.max_tau = env.max_tau
        self.period = env.period
        self.controller = HomingController(
            sc.gains, sc.law_vehicle, sc.array, sc.current_mode, sc.k_obs,
            sc.current_estimate0_body, sc.free_direction0, sc.estimate_rate,
            max_force_N=env.max_tau[0],
            max_torque_Nm=env.max_tau[1:4])
        self.last_command = None

    def reset(self):
        self.controller.reset()
        self.last_command = None

    def __call__(self, obs):
        fresh = bool(obs["usbl_fix_fresh"])
        m = Measurement.from_fix(obs["usbl_fix_m"] if fresh else None,
                                 obs["velocity_water_mps"], obs["angular_velocity_radps"],
                                 obs["attitude_quat"], obs.get("current_ned_mps"),
                                 float(obs["usbl_fix_age_s"][0]) if fresh else 0.0,
                                 current_rate_ned_mps2=obs.get("current_rate_ned_mps2"),
                                 current_accel_ned_mps3=obs.get("current_accel_ned_mps3"))
        cmd = self.controller.step(m, self.period)
        self.last_command = cmd
        return np.clip(cmd.tau / self.max_tau, -1.0, 1.0)  # exact: τ is already clipped


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="usbl_homing.gym:HomingEnv")

__all__ = ["HomingEnv", "LawPolicy", "ENV_ID"]
