"""Hypothesis-generated mutations of the shipped presets, through the loader and the command
line: each case is either refused with one line naming a field (exit 2), or runs with finite
outputs and one of the documented statuses. A fixed example budget keeps CI's time bounded."""

import json
import math
import tomllib
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usbl_homing.cli import main
from usbl_homing.runner import STATUSES
from usbl_homing.scenario import FIELDS, ScenarioError, load_scenario, preset_text, scenario_presets

PRESETS = scenario_presets()
KEYS = [f.key for f in FIELDS if "." in f.key]

hostile_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-308, -1e-308, 1e308, -1e308, 1e-200, 1e300, 2 ** 63, -1]),
    st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
)
values = st.one_of(
    hostile_numbers,
    st.lists(hostile_numbers, min_size=0, max_size=7),
    st.lists(st.lists(hostile_numbers, min_size=3, max_size=3), min_size=1, max_size=5),
    st.text(max_size=12),
    st.booleans(),
    st.sampled_from(["r_min", "control", "level", "sampled", "continuous", "observer",
                     "known", "none", "innovation", "neutral", "cubic", "gauss-markov",
                     "series"]),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)
hostile = st.tuples(st.sampled_from(KEYS + ["simulation.mode", "controller.current",
                                            "vehicle.junk", "nope.key"]), values)
# plausible edits too, so that many cases load and run: a present number scaled
scaled = st.tuples(st.sampled_from(KEYS), st.floats(min_value=0.2, max_value=5.0))
mutation = st.one_of(hostile, scaled.map(lambda kv: ("*", kv)))


def mutate(data, edits):
    for path, value in edits:
        if path == "*":  # scale the value at a key, if it is a number or list of numbers
            path, factor = value
            sec, key = path.split(".", 1)
            old = data.get(sec, {}).get(key) if isinstance(data.get(sec), dict) else None
            if isinstance(old, (int, float)) and not isinstance(old, bool):
                data[sec][key] = float(old) * factor
            elif isinstance(old, list) and all(isinstance(x, (int, float)) and not isinstance(
                    x, bool) for x in old):
                data[sec][key] = [float(x) * factor for x in old]
            continue
        sec, key = path.split(".", 1)
        if not isinstance(data.get(sec), dict):
            data[sec] = {}
        data[sec][key] = value
    return data


OUTCOMES = {}


def one_line_error(exc):
    msg = str(exc)
    assert msg and "\n" not in msg, msg
    head = msg.split(":", 1)[0]
    assert head, msg  # names a field (or the file) before the colon
    return msg


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(st.sampled_from(PRESETS), st.lists(mutation, min_size=1, max_size=3))
def test_loader_refuses_cleanly_or_loads(name, edits):
    data = mutate(tomllib.loads(preset_text(name)), edits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # warnings are allowed; errors must be clean
        with np.errstate(all="raise"):  # no NumPy RuntimeWarning escapes the loader
            try:
                load_scenario(data)
            except ScenarioError as exc:
                one_line_error(exc)


def finite_summary(summary):
    for v in summary.values():
        if isinstance(v, float):
            assert math.isfinite(v)
        elif isinstance(v, dict):
            finite_summary(v)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(st.sampled_from(PRESETS), st.lists(mutation, min_size=1, max_size=2))
def test_command_line_exits_2_or_runs_to_a_documented_status(tmp_path_factory, name, edits):
    data = mutate(tomllib.loads(preset_text(name)), edits)
    # keep each run short: at most 30 s of simulated time
    sim = data.get("simulation") if isinstance(data.get("simulation"), dict) else None
    if sim is not None and isinstance(sim.get("t_max_s"), (int, float)) and not isinstance(
            sim.get("t_max_s"), bool) and math.isfinite(sim["t_max_s"]) and sim["t_max_s"] > 30:
        sim["t_max_s"] = 30.0
    elif sim is not None and "t_max_s" not in sim:
        sim["t_max_s"] = 30.0
    import tomli_w  # noqa: F401  (hypothesis values are TOML-safe only through a writer)
    text = tomli_w.dumps(data)
    tmp = tmp_path_factory.mktemp("fuzz")
    path = tmp / "s.toml"
    path.write_text(text)
    out = tmp / "o"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["run", str(path), "--out", str(out), "--no-plots"])
    OUTCOMES[code] = OUTCOMES.get(code, 0) + 1
    if code == 2:
        assert not out.exists()
        return
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] in STATUSES
    assert code == {"arrived": 0, "stopped-short": 1, "timeout": 1, "diverged": 3}[
        summary["status"]]
    if summary["status"] != "diverged":
        finite_summary(summary)


def test_the_fuzz_reached_both_branches():
    """The budget above exercised refusals and real runs alike (run after it)."""
    if not OUTCOMES:
        pytest.skip("run together with the command-line fuzz test")
    print(OUTCOMES)
    assert OUTCOMES.get(2, 0) > 0 and sum(v for k, v in OUTCOMES.items() if k != 2) > 0, OUTCOMES


gym_argument = st.one_of(hostile_numbers, st.none(), st.text(max_size=4), st.booleans(),
                         st.sampled_from([0.05, 0.1, 0.2, 1.0, 5, 1e4, 3.5e7, 2 ** 70]))
gym_arguments = st.fixed_dictionaries({}, optional={
    name: gym_argument for name in ("control_period_s", "max_range_m", "w_progress",
                                    "w_effort", "w_arrival")})
GYM_OUTCOMES = {}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(gym_arguments)
def test_gym_env_arguments_are_one_line_refusals_or_a_working_env(kw):
    """HomingEnv's arguments through the loader's checks: a refusal is one line naming the
    argument; an accepted env resets and steps with observations inside its space."""
    gym = pytest.importorskip("usbl_homing.gym")
    if "paper-3" not in GYM_OUTCOMES:
        GYM_OUTCOMES["paper-3"] = load_scenario("paper-3")
    sc = GYM_OUTCOMES["paper-3"]
    try:
        env = gym.HomingEnv(sc, **kw)
    except ValueError as exc:
        msg = one_line_error(exc)
        assert msg.split(":", 1)[0] in kw, msg
        GYM_OUTCOMES["refused"] = GYM_OUTCOMES.get("refused", 0) + 1
        return
    GYM_OUTCOMES["accepted"] = GYM_OUTCOMES.get("accepted", 0) + 1
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, _, terminated, truncated, info = env.step(np.zeros(4))
    assert env.observation_space.contains(obs) and info["status"] is None


def test_the_gym_fuzz_reached_both_branches():
    if "paper-3" not in GYM_OUTCOMES:
        pytest.skip("run together with the Gym fuzz test")
    assert GYM_OUTCOMES.get("refused", 0) > 0 and GYM_OUTCOMES.get("accepted", 0) > 0
