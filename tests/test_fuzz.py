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
from usbl_homing.engine.runner import STATUSES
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


# ---------------------------------------------------------------- the output and resume contracts
# (outdir.py, campaign.py): whatever is done to a campaign's table, whatever a place holds,
# whatever damage a run's files carry: a one-line refusal (exit 2) that changes nothing, or
# an honest result; never a traceback, a user's file lost, or a temporary left behind.

def _one_line(capsys, start="usbl-homing: error: "):
    err = capsys.readouterr().err
    assert err.startswith(start) and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def _temporaries(d):
    return [p for p in d.rglob("*") if ".tmp-" in p.name or ".old-" in p.name
            or "staging" in p.name]


def _short_mc(t_max):
    return preset_text("monte-carlo").replace("t_max_s = 1500.0", f"t_max_s = {t_max}")


def _campaign_args(src, out):
    return ["campaign", str(src), "--runs", "5", "--seed", "4", "--out", str(out),
            "--no-plots", "--no-progress", "--workers", "1", "--resume"]


@pytest.fixture(scope="module")
def finished_campaign(tmp_path_factory):
    from usbl_homing.io.output import read_csv_table

    tmp = tmp_path_factory.mktemp("fuzz-campaign")
    src = tmp / "mc.toml"
    src.write_text(_short_mc(30.0))
    assert main(_campaign_args(src, tmp / "c")[:-1]) == 0
    return src, tmp / "c", read_csv_table(tmp / "c" / "campaign.csv")


table_edit = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("delete_line"), st.integers(0, 6)),
    st.tuples(st.just("repeat_line"), st.integers(0, 6)),
    st.tuples(st.just("swap_lines"), st.integers(0, 6), st.integers(0, 6)),
    st.tuples(st.just("byte"), st.floats(0.0, 1.0), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=12)),
    st.tuples(st.just("swap_columns"), st.integers(0, 60), st.integers(0, 60)),
)


def _edit_table(data, edit):
    lines = data.splitlines(keepends=True)
    kind = edit[0]
    if kind == "truncate":
        return data[:int(edit[1] * len(data))]
    if kind in ("delete_line", "repeat_line", "swap_lines") and lines:
        i = edit[1] % len(lines)
        if kind == "delete_line":
            del lines[i]
        elif kind == "repeat_line":
            lines.insert(i, lines[i])
        else:
            j = edit[2] % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
        return b"".join(lines)
    if kind == "byte" and data:
        i = min(int(edit[1] * len(data)), len(data) - 1)
        return data[:i] + bytes([edit[2]]) + data[i + 1:]
    if kind == "insert":
        i = int(edit[1] * len(data))
        return data[:i] + edit[2] + data[i:]
    if kind == "swap_columns" and lines:
        cols = lines[0].rstrip(b"\n").split(b",")
        i, j = edit[1] % len(cols), edit[2] % len(cols)
        cols[i], cols[j] = cols[j], cols[i]
        return b",".join(cols) + b"\n" + b"".join(lines[1:])
    return data


@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(table_edit, min_size=1, max_size=3))
def test_resume_of_a_tampered_table_refuses_or_completes_the_campaign(
        finished_campaign, tmp_path_factory, capsys, edits):
    """--resume after any edit of campaign.csv: exit 2 in one line with the table left as
    it was, or exit 0 with each run exactly once under the campaign's header (and, when the
    edits only moved, removed or repeated whole lines, exactly the uninterrupted rows)."""
    import shutil

    from usbl_homing.io.output import read_csv_table

    src, camp, rows = finished_campaign
    out = tmp_path_factory.mktemp("fuzz-resume") / "c"
    shutil.copytree(camp, out)
    table = out / "campaign.csv"
    data = table.read_bytes()
    header = data.splitlines(keepends=True)[0]
    for edit in edits:
        data = _edit_table(data, edit)
    table.write_bytes(data)
    capsys.readouterr()
    code = main(_campaign_args(src, out))
    assert code in (0, 2)
    if code == 2:
        err = _one_line(capsys)
        assert "--resume" in err
        assert table.read_bytes() == data
        return
    got = read_csv_table(table)
    assert table.read_bytes().splitlines(keepends=True)[0] == header
    assert sorted(r["run"] for r in got) == list(range(5))
    if all(e[0] in ("truncate", "delete_line", "repeat_line", "swap_lines") for e in edits):
        def key(r):
            return {k: v for k, v in r.items() if k != "wall_time_s"}
        assert sorted(map(key, got), key=lambda r: r["run"]) == \
            sorted(map(key, rows), key=lambda r: r["run"])


# what a user may have put in an output place: (path, bytes)
user_files = st.lists(st.tuples(
    st.sampled_from(["compare.csv", "compare.json", "report.html", "compare.png", "notes.txt",
                     "replay.csv", "replay.json", "replay_bag/metadata.yaml",
                     "replay_bag/mine.mcap", "campaigns/alos/campaign.csv",
                     "campaigns/alos/notes.txt", "sub/deep/x.bin", ".hidden",
                     ".usbl-homing-manifest.json"]),
    st.binary(max_size=40)), max_size=3, unique_by=lambda t: t[0])


@pytest.fixture(scope="module")
def recorded_bag(tmp_path_factory):
    pytest.importorskip("rosbags")
    from usbl_homing.io.interop.rosbag import export_rosbag2
    from usbl_homing.io.output import write_run
    from usbl_homing.engine.runner import simulate

    tmp = tmp_path_factory.mktemp("fuzz-bag")
    write_run(tmp / "run", simulate(load_scenario("close-range")), plots=False)
    export_rosbag2(tmp / "run", tmp / "bag", scenario="close-range")
    return tmp / "bag"


def _snapshot(d):
    from pathlib import Path

    return {p.relative_to(d).as_posix(): p.read_bytes() for p in Path(d).rglob("*")
            if p.is_file()}


@settings(max_examples=24, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["compare", "replay"]), user_files)
def test_compare_and_replay_never_touch_a_users_files(recorded_bag, tmp_path_factory, capsys,
                                                      command, files):
    """An output place holding any files a user put there: refused in one line with every
    file as it was; a place with nothing in it is written, with its manifest."""
    from pathlib import Path

    root = tmp_path_factory.mktemp("fuzz-place")
    out = root / "out"
    out.mkdir()
    for name, content in files:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(content)
    before = _snapshot(out)
    if command == "compare":
        src = root / "mc.toml"
        src.write_text(_short_mc(20.0))
        argv = ["compare", str(src), "--laws", "batista2009,alos", "--runs", "2",
                "--workers", "1", "--out", str(out), "--no-progress", "--no-plots"]
    else:
        argv = ["replay", str(recorded_bag), "--topics",
                str(Path(__file__).resolve().parents[1] / "examples" / "replay-topics.toml"),
                "--scenario", "close-range", "--out", str(out)]
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(argv)
    if before:
        assert code == 2
        err = _one_line(capsys)
        assert "--out" in err
        assert _snapshot(out) == before
    else:
        assert code == 0, capsys.readouterr().err
        assert (out / ".usbl-homing-manifest.json").is_file()
    assert _temporaries(root) == []


@pytest.fixture(scope="module")
def run_to_export(tmp_path_factory):
    from usbl_homing.io.output import write_run
    from usbl_homing.engine.runner import simulate

    tmp = tmp_path_factory.mktemp("fuzz-export")
    write_run(tmp / "run", simulate(load_scenario("close-range")), plots=False)
    return tmp / "run"


file_edit = st.tuples(st.sampled_from(["run.csv", "summary.json"]), table_edit)


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(file_edit, min_size=1, max_size=3))
def test_export_of_a_damaged_run_refuses_in_one_line_or_exports_it(
        run_to_export, tmp_path_factory, capsys, edits):
    """Any edit of run.csv or summary.json: exit 2 in one line naming RUN_DIR, --scenario or
    --out and no bag, or a bag with one /odom message per row of the log as it reads back."""
    pytest.importorskip("rosbags")
    import shutil

    from usbl_homing.io.interop.rosbag import read_messages
    from usbl_homing.io.output import read_csv

    root = tmp_path_factory.mktemp("fuzz-exp")
    d = root / "run"
    shutil.copytree(run_to_export, d)
    for name, edit in edits:
        (d / name).write_bytes(_edit_table((d / name).read_bytes(), edit))
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["export", str(d), "--format", "rosbag2", "--out", str(root / "bag"),
                     "--scenario", "close-range"])
    assert code in (0, 2)
    if code == 2:
        err = _one_line(capsys)
        assert any(k in err for k in ("RUN_DIR", "--scenario", "--out")), err
        assert not (root / "bag").exists()
    else:
        n = len(read_csv(d / "run.csv")["t"])
        assert len(read_messages(root / "bag", ["/odom"])["/odom"][1]) == n
    assert _temporaries(root) == []
