"""Every input bounded, every refusal one line (issue 22, the input side): the step API and
the Gym env checked by the loader's own field table and step checks, [random] supports and
perturbed plants, integers beyond 64 bits, deep nesting, vehicle files of the wrong shape,
replay's time base, and the receiver array's set-up for 1,000 receivers."""

import os
import tomllib
import tracemalloc

import numpy as np
import pytest

from usbl_homing.controller import HomingController, Measurement
from usbl_homing.scenario import (FIELD, Distribution, ScenarioError, load_scenario,
                                  preset_text, vehicle_text)
from usbl_homing.model.usbl import ReceiverArray

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # step, ballast notices


def preset(name):
    return tomllib.loads(preset_text(name))


def edited(name, **tables):
    """Preset ``name`` with the given tables updated ({"section": {key: value}})."""
    d = preset(name)
    for sec, keys in tables.items():
        d.setdefault(sec, {}).update(keys)
    return d


def one_line_refusal(source, *needles):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(source)
    text = str(exc.value)
    assert "\n" not in text and len(text) < 600, text
    for needle in needles:
        assert needle in text, text
    return text


# ------------------------------------------------------------------ 8: the step API

def first_fix(**changes):
    kw = dict(position_body_m=[100.0, 20.0, 5.0], velocity_water_mps=[1.0, 0.0, 0.0],
              angular_velocity_radps=[0.0, 0.0, 0.01], attitude_quat=[1.0, 0.0, 0.0, 0.0])
    kw.update(changes)
    return kw


@pytest.mark.parametrize("field,value,bound", [
    ("velocity_water_mps", [1e300, 0.0, 0.0], "initial.velocity_body_mps"),
    ("velocity_water_mps", [51.0, 0.0, 0.0], "initial.velocity_body_mps"),
    ("angular_velocity_radps", [0.0, 0.0, 1e300], "initial.angular_velocity_body_radps"),
    ("current_ned_mps", [1e300, 0.0, 0.0], "current.velocity_ned_mps"),
    ("position_body_m", [1e300, 0.0, 0.0], "target.position_ned_m"),
    ("fix_age_s", 1e300, "simulation.t_max_s"),
])
def test_measurement_bounds_come_from_the_loaders_field_table(field, value, bound):
    """A value beyond the range the loader allows for the same quantity is refused, naming
    the argument and the field whose range applies (a 1e300 m/s known current was taken as
    zero: its norm overflowed)."""
    with pytest.raises(ValueError, match=f"^{field}: .*must be in .*{bound}"):
        Measurement.from_fix(**first_fix(**{field: value}))
    lo, hi = FIELD[bound].low, FIELD[bound].high
    if np.ndim(value):  # just inside the field's range: accepted
        inside = [0.999 * hi, 0.0, 0.0] if field != "position_body_m" else [100.0, 0, 0]
        Measurement.from_fix(**first_fix(**{field: inside}))
    assert lo < hi


def test_a_tiny_fix_whose_norm_underflows_is_refused():
    with pytest.raises(ValueError, match="^position_body_m: its range must be at least"):
        Measurement.from_fix(**first_fix(position_body_m=[1e-170, 1e-170, 0.0]))


@pytest.mark.parametrize("dt", [1e300, 1e10, 101.0])
def test_absurd_dt_is_refused_and_changes_no_state(dt):
    """dt = 1e300 returned a command and left the state NaN; 1e10 made the observer's
    current 4e40 m/s. Both are beyond simulation.control_period_s's range."""
    ctl = HomingController.from_scenario(load_scenario("paper-3"))
    m = Measurement.from_fix(**first_fix())
    with pytest.raises(ValueError, match="^dt: must be in .*simulation.control_period_s"):
        ctl.step(m, dt)
    assert ctl.observer_state is None and ctl.d2 is None
    ctl.step(m, 0.1)
    assert np.all(np.isfinite(ctl.observer_state))


def test_the_step_accepts_a_period_exactly_when_the_loader_does():
    """paper-3 (k1 = 0.6 1/s ... and the observer): a dt is refused by step() iff the loader
    refuses it as simulation.control_period_s (the sampled loop's limits, checks.py)."""
    sc = load_scenario("paper-3")
    m = Measurement.from_fix(**first_fix())
    verdicts = []
    for T in (0.1, 0.2, 0.5, 1.0, 3.0, 5.0):
        try:
            load_scenario(edited("paper-3", simulation={"control_period_s": T}))
            loader_ok = True
        except ScenarioError:
            loader_ok = False
        ctl = HomingController.from_scenario(sc)
        try:
            ctl.step(m, T)
            step_ok = True
        except ValueError as exc:
            assert str(exc).startswith("dt: ")
            step_ok = False
        verdicts.append((T, loader_ok, step_ok))
    assert all(a == b for _, a, b in verdicts), verdicts
    assert {a for _, a, _ in verdicts} == {True, False}  # both verdicts reached


# ------------------------------------------------------------------ 9, 21: the Gym env

try:
    from usbl_homing import gym
except ImportError:  # the [gym] extra
    gym = None


def far_start_scenario(distance=20_000.0):
    d = edited("paper-3", initial={"position_ned_m": [0.0, 0.0, 0.0]},
               target={"position_ned_m": [distance, 0.0, 0.0]})
    return load_scenario(d)


@pytest.mark.skipif(gym is None, reason="gymnasium not installed")
def test_a_legal_start_20_km_away_is_observed_not_diverged():
    env = gym.HomingEnv(far_start_scenario())
    obs, info = env.reset(seed=0)
    assert obs["usbl_fix_fresh"] == 1 and env.observation_space.contains(obs)
    assert np.linalg.norm(obs["usbl_fix_m"]) > 19_000
    obs, _, terminated, truncated, info = env.step(np.zeros(4))
    assert info["status"] is None and not terminated and env.observation_space.contains(obs)


@pytest.mark.skipif(gym is None, reason="gymnasium not installed")
def test_env_arguments_are_refused_naming_them():
    sc = load_scenario("paper-3")
    for kw, match in [(dict(max_range_m=0), "^max_range_m: must be > 0"),
                      (dict(max_range_m=-1.0), "^max_range_m:"),
                      (dict(w_progress="a"), "^w_progress: must be a finite number"),
                      (dict(w_effort=True), "^w_effort:"),
                      (dict(w_progress=10 ** 400), "^w_progress: must be a finite number"),
                      (dict(w_arrival=np.inf), "^w_arrival:"),
                      (dict(control_period_s="0.1"), "^control_period_s: must be a number"),
                      (dict(control_period_s=5),
                       r"^control_period_s: .* spectral radius [0-9.]+ > 1")]:
        with pytest.raises(ValueError, match=match):
            gym.HomingEnv(sc, **kw)
    with pytest.raises(ValueError, match="^max_range_m: the scenario's start is 20000 m"):
        gym.HomingEnv(far_start_scenario(), max_range_m=1e4)
    with pytest.raises(ValueError, match=r"^control_period_s: .* spectral radius [0-9.]+ > 1"):
        gym.HomingEnv("paper-3", control_period_s=5)


@pytest.mark.skipif(gym is None, reason="gymnasium not installed")
def test_env_control_period_is_refused_exactly_when_the_loader_refuses_it():
    sc = load_scenario("paper-3")
    for T in (0.05, 0.1, 0.13, 0.2, 1.0, 5.0, 0.015):
        try:
            load_scenario(edited("paper-3", simulation={"control_period_s": T}))
            loader_ok = True
        except ScenarioError:
            loader_ok = False
        try:
            gym.HomingEnv(sc, control_period_s=T)
            env_ok = True
        except ValueError as exc:
            assert str(exc).startswith("control_period_s: ")
            env_ok = False
        assert env_ok == loader_ok, T


@pytest.mark.skipif(gym is None, reason="gymnasium not installed")
def test_step_before_reset_is_a_clear_error():
    env = gym.HomingEnv("paper-3")
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4))


# ------------------------------------------------------------------ 10: [random] and factors

@pytest.mark.parametrize("key,spec,field", [
    ("initial_velocity_body_mps", {"normal": [[0.0] * 3, [1e7] * 3]}, "initial.velocity_body_mps"),
    ("initial_euler_deg", {"uniform": [[0.0] * 3, [0.0, 0.0, 1000.0]]}, "initial.euler_deg"),
    ("initial_angular_velocity_body_radps", {"normal": [[0.0] * 3, [0.0, 0.0, 4.0]]},
     "initial.angular_velocity_body_radps"),
    ("start_range_m", {"uniform": [10.0, 9.9999e6]}, "initial.position_ned_m"),
])
def test_a_draw_that_can_leave_its_fields_range_is_refused_at_load(key, spec, field):
    d = preset("monte-carlo")
    d["random"] = {key: spec}
    one_line_refusal(d, f"random.{key}", field)


def test_a_draw_inside_the_range_loads_and_a_stray_draw_names_the_field():
    load_scenario(edited("monte-carlo", random={
        "initial_velocity_body_mps": {"normal": [[1.0, 0, 0], [0.5, 0.5, 0.5]]}}))
    # a distribution built past the load check: the drawn value is still checked
    dist = Distribution("uniform", np.zeros(3), np.full(3, 1e3), "initial.velocity_body_mps")
    with pytest.raises(ScenarioError, match="^initial.velocity_body_mps: each value must be"):
        dist.draw(np.random.default_rng(0))


def test_fixed_uncertainty_factors_go_through_the_step_check():
    """mass_factors 0.001 made the run diverge at 0.1 s: the perturbed plant's rates are
    beyond RK4's limit at dt, refused like the nominal plant's."""
    one_line_refusal(edited("paper-1", uncertainty={
        "mass_factors": [0.001] * 3, "inertia_factors": [1.0] * 3,
        "linear_damping_factors": [1.0] * 6, "quadratic_damping_factors": [1.0] * 6}),
        "uncertainty.mass_factors", "RK4")
    load_scenario(edited("paper-1", uncertainty={  # a moderate perturbation still loads
        "mass_factors": [0.8] * 3, "inertia_factors": [1.2] * 3,
        "linear_damping_factors": [1.1] * 6, "quadratic_damping_factors": [0.9] * 6}))


def test_a_drawn_fraction_is_checked_at_its_fastest_corner():
    """paper-1 at dt = 0.1 s: the nominal plant's fastest rate (K_p/J_xx, 2.13 1/s) gives
    0.21; a fraction of 0.9 can draw J x 0.1 and K_p x 1.9, i.e. 4.0 > 2.785: refused."""
    sim = {"dt_s": 0.1, "control_period_s": 0.1}
    load_scenario(edited("paper-1", simulation=sim, uncertainty={"fraction": 0.2}))
    one_line_refusal(edited("paper-1", simulation=sim, uncertainty={"fraction": 0.9}),
                     "uncertainty.fraction = 0.9", "RK4")


# ------------------------------------------------------------------ 14, 15, 16, 17: files

def test_an_integer_beyond_64_bits_is_one_line_naming_the_key(tmp_path):
    text = preset_text("paper-1").replace("t_max_s = 1500.0", "t_max_s = 1" + "0" * 400)
    assert "t_max_s = 1000" in text
    (tmp_path / "big.toml").write_text(text)
    one_line_refusal(tmp_path / "big.toml", "simulation.t_max_s", "64-bit")
    d = preset("paper-1")
    d["simulation"]["t_max_s"] = 10 ** 400  # a dict given in Python: the same check
    one_line_refusal(d, "simulation.t_max_s")
    d["simulation"]["t_max_s"] = 10 ** 5000  # beyond what Python converts to text
    one_line_refusal(d, "simulation.t_max_s", "about 5000 digits")
    (tmp_path / "huge.toml").write_text(text.replace("1" + "0" * 400, "1" + "0" * 5000))
    one_line_refusal(tmp_path / "huge.toml", "huge.toml", "64-bit")


def test_an_integer_of_2_64_in_a_vehicle_files_full_tables_is_one_line(tmp_path):
    vehicle = vehicle_text("remus100").replace("gravity_mps2 = 9.81", f"gravity_mps2 = {2 ** 64}")
    assert str(2 ** 64) in vehicle
    (tmp_path / "v.toml").write_text(vehicle)
    d = edited("paper-1", vehicle={})
    d["vehicle"] = {"file": "v.toml"}
    d["plant"] = {"model": "full"}
    d["simulation"].update(mode="sampled", control_period_s=0.1)
    (tmp_path / "s.toml").write_text(__import__("tomli_w").dumps(d))
    one_line_refusal(tmp_path / "s.toml", "full.gravity_mps2", "64-bit", "v.toml")


@pytest.mark.parametrize("nest", ["x = " + "[" * 500 + "]" * 500,
                                  "x = " + "{a = " * 500 + "1" + "}" * 500])
def test_toml_nested_500_deep_is_one_line(tmp_path, nest):
    p = tmp_path / "deep.toml"
    p.write_text(nest + "\n")
    one_line_refusal(p, "nested too deeply")
    from usbl_homing.campaigns.campaign import _source_dict  # campaign and compare read it the same way

    with pytest.raises(ScenarioError, match="nested too deeply"):
        _source_dict(str(p))


@pytest.mark.parametrize("table,value", [("source", 7), ("actuators", 0), ("model", "x"),
                                         ("full", [1, 2])])
def test_a_vehicle_file_whose_table_is_a_value_is_one_line(tmp_path, table, value):
    import tomli_w

    data = tomllib.loads(vehicle_text("remus100"))
    data[table] = value
    (tmp_path / "v.toml").write_text(tomli_w.dumps(data))
    d = preset("paper-1")
    d["vehicle"] = {"file": str(tmp_path / "v.toml")}
    one_line_refusal(d, f"{table} must be a table", "v.toml")


def test_campaign_reads_the_scenario_through_the_loaders_checks(tmp_path):
    from usbl_homing.campaigns.campaign import _source_dict

    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"name = 1\n\xff\xfe\x00garbage")
    with pytest.raises(ScenarioError, match="not a UTF-8 text file"):
        _source_dict(str(binary))
    sparse = tmp_path / "sparse.toml"
    with open(sparse, "wb") as fh:
        fh.truncate(3 * 10 ** 9)  # 3 GB, sparse: no disk used
    for call in (_source_dict, load_scenario):
        with pytest.raises(ScenarioError, match="more than 50000000 bytes"):
            call(str(sparse))


# ------------------------------------------------------------------ 24, 25: messages

@pytest.mark.parametrize("tables,field", [
    ({"simulation": {"mode": "sampled", "control_period_s": 0.1},
      "sensors": {"roll_pitch_sigma_deg": 5e-324}}, "sensors.roll_pitch_sigma_deg"),
    ({"controller": {"K2": [1e-300, 1e-300, 1e-300]}}, "controller.K2"),
    ({"initial": {"free_direction_body": [1e-300, 0.0, 0.0]}}, "initial.free_direction_body"),
])
def test_a_tiny_value_that_would_underflow_names_its_field(tables, field):
    one_line_refusal(edited("paper-1", **tables), field, "underflow")


def test_zero_yaw_damping_names_the_field_or_runs_with_the_papers_law():
    lin = [70.0, 100.0, 100.0, 0.0, 0.0, 0.0]
    sc = load_scenario(edited("paper-1", vehicle={"linear_damping": lin}))  # batista2009
    assert sc.vehicle.linear_damping[5] == 0.0
    one_line_refusal(edited("paper-1", vehicle={"linear_damping": lin}, simulation={
        "mode": "sampled", "control_period_s": 0.1}, controller={"law": "pure-pursuit"}),
        "vehicle.linear_damping", "N_r = 0")


@pytest.mark.parametrize("path,what", [("/dev/zero", "not a regular file"),
                                       (".", "is a directory"), ("", "empty")])
def test_vehicle_file_that_is_not_a_file_says_what_it_is(path, what):
    if path == "/dev/zero" and not os.path.exists(path):
        pytest.skip("no /dev/zero")
    d = preset("paper-1")
    d["vehicle"] = {"file": path}
    text = one_line_refusal(d, "vehicle.file", what)
    assert "no such file" not in text


def test_a_choice_error_echoes_at_most_80_characters_of_the_value():
    text = one_line_refusal(edited("paper-1", simulation={"mode": "x" * 5000}),
                            "simulation.mode: must be one of")
    assert len(text) < 200


@pytest.mark.parametrize("argv", [["run"], ["run", "paper-1"], ["campaign", "paper-1", "--runs",
                                  "0", "--out", "x"], ["bogus"], [],
                                  ["run", "paper-1", "--out", "x", "--log-format", "y" * 5000]])
def test_argparse_errors_are_one_line_exit_2(argv, capsys):
    from usbl_homing.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.startswith("usbl-homing: error: ") and err.count("\n") == 1, err
    assert len(err) < 400


# ------------------------------------------------------------------ 13: 1,000 receivers

def test_times_map_is_g_times_the_incidence_matrix():
    """The closed form of G B (column k: the pairs (k, j) minus the pairs (i, k)) against
    the dense product, and H_R's singular values against numpy's SVD of H_R."""
    rng = np.random.default_rng(3)
    arr = ReceiverArray(rng.normal(size=(23, 3)) * 0.3)
    i, j = arr.pairs
    B = np.zeros((i.size, arr.n_receivers))
    B[np.arange(i.size), i] = 1.0
    B[np.arange(i.size), j] = -1.0
    np.testing.assert_allclose(arr.times_map, arr.direction_matrix @ B, rtol=0, atol=1e-9)
    np.testing.assert_allclose(arr.singular_values,
                               np.linalg.svd(arr.H_R, compute_uv=False), rtol=1e-12)


def test_a_1000_receiver_array_sets_up_without_the_dense_incidence_matrix():
    """1,000 receivers (the documented maximum): B would be 499,500 x 1,000 floats (4 GB);
    the set-up (arrays, direction covariance, the coplanarity and conditioning checks) now
    peaks below 300 MB."""
    from usbl_homing.sensing.sensors import direction_covariance

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1000, 3))
    pts = 0.2 * pts / np.linalg.norm(pts, axis=1)[:, None]
    tracemalloc.start()
    try:
        arr = ReceiverArray(pts)
        ua = arr.arrays()
        cov = direction_covariance(arr, 1e-6)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 300e6, peak
    assert ua.GB.shape == (3, 1000) and np.all(np.isfinite(cov))
    # G B T is the identity for non-coplanar receivers (eqs. 3-4 compose to d)
    np.testing.assert_allclose(ua.plane_wave_map, np.eye(3), atol=1e-9)


# ------------------------------------------------------------------ 11, 20: replay's inputs

T0 = 1_700_000_000 * 10 ** 9  # epoch time, ns
TOPICS = """[fix]
topic = "/usbl/fix"
type = "{fix_type}"
max_age_s = {fix_age}
[dvl]
topic = "/dvl"
type = "geometry_msgs/msg/TwistStamped"
[imu]
topic = "/imu"
type = "sensor_msgs/msg/Imu"
"""


def write_bag(path, stamps, fix_values=None):
    """A rosbag2 of a fix (PointStamped, or Float64MultiArray with ``fix_values``), DVL and
    IMU, with the header stamps ``stamps[topic]`` (ns); bag times = header stamps."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from usbl_homing.io.interop.rosbag import _Messages, typestore

    ts = typestore()
    mk = _Messages(ts)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        kind = "std_msgs/msg/Float64MultiArray" if fix_values else \
            "geometry_msgs/msg/PointStamped"
        conns = {"/usbl/fix": w.add_connection("/usbl/fix", kind, typestore=ts),
                 "/dvl": w.add_connection("/dvl", "geometry_msgs/msg/TwistStamped",
                                          typestore=ts),
                 "/imu": w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)}
        for topic, times in stamps.items():
            for ns in times:
                if topic == "/usbl/fix":
                    msg = (mk.multiarray(fix_values, ("a",) * len(fix_values)) if fix_values
                           else mk.point_stamped(ns, "base_link_frd", [100.0, 10.0, 5.0]))
                elif topic == "/dvl":
                    msg = mk.twist_stamped(ns, "base_link_frd", [1.0, 0.0, 0.0])
                else:
                    msg = mk.imu(ns, "base_link_frd", [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
                w.write(conns[topic], max(ns, 1), ts.serialize_cdr(msg, msg.__msgtype__))


def regular(rate_hz, seconds, start=T0):
    return [start + int(k * 1e9 / rate_hz) for k in range(int(seconds * rate_hz))]


def topics_file(tmp_path, fix_type="geometry_msgs/msg/PointStamped", fix_age="10.0"):
    p = tmp_path / "topics.toml"
    p.write_text(TOPICS.format(fix_type=fix_type, fix_age=fix_age))
    return p


@pytest.fixture(scope="module")
def replay_mod():
    pytest.importorskip("rosbags")
    from usbl_homing.io.interop import replay

    return replay


def test_replay_of_one_time_base_runs(tmp_path, replay_mod):
    """The control case: DVL and IMU start 5 s before the fix (acquisition), all epoch."""
    write_bag(tmp_path / "bag", {"/usbl/fix": regular(1, 20, T0 + 5 * 10 ** 9),
                                 "/dvl": regular(10, 25), "/imu": regular(10, 25)})
    rows, summary = replay_mod.replay(tmp_path / "bag",
                                      replay_mod.read_topics(topics_file(tmp_path)),
                                      load_scenario("paper-3"))
    assert summary["instants"] == 250 and summary["commanded"] > 150


@pytest.mark.parametrize("case", ["imu stamped 0", "one imu sample 1e6 s late",
                                  "dvl from another clock"])
def test_replay_refuses_a_time_base_that_does_not_line_up(tmp_path, replay_mod, case):
    """A header stamp 0 beside epoch time made replay step ~1.7e10 instants (27 MB/s);
    one IMU sample 1e6 s late ended in a MemoryError: refused before any stepping, naming
    the topic and the spans."""
    stamps = {"/usbl/fix": regular(1, 20), "/dvl": regular(10, 20), "/imu": regular(10, 20)}
    if case == "imu stamped 0":
        stamps["/imu"] = [0] * 200
    elif case == "dvl from another clock":
        stamps["/dvl"] = regular(10, 20, start=10 ** 9)
    else:
        stamps["/imu"] = stamps["/imu"] + [T0 + 10 ** 15]
    write_bag(tmp_path / "bag", stamps)
    topics = replay_mod.read_topics(topics_file(tmp_path))
    with pytest.raises(ScenarioError) as exc:
        replay_mod.replay(tmp_path / "bag", topics, load_scenario("paper-3"))
    text = str(exc.value)
    assert "\n" not in text and "/imu" in text and "/dvl" in text and "/usbl/fix" in text
    if case == "one imu sample 1e6 s late":
        assert text.startswith("imu.topic: /imu has a sample 999981 s after"), text
    else:
        assert "do not overlap" in text, text


def test_a_short_float64multiarray_fix_is_one_line(tmp_path, replay_mod):
    write_bag(tmp_path / "bag", {"/usbl/fix": regular(1, 5), "/dvl": regular(10, 5),
                                 "/imu": regular(10, 5)}, fix_values=[0.1, 0.2])
    topics = replay_mod.read_topics(topics_file(tmp_path, "std_msgs/msg/Float64MultiArray"))
    with pytest.raises(ScenarioError, match="^fix.topic: .* has 2 elements; it needs 3"):
        replay_mod.replay(tmp_path / "bag", topics, load_scenario("paper-3"))


def test_a_binary_metadata_yaml_and_a_huge_max_age_are_one_line(tmp_path, replay_mod):
    write_bag(tmp_path / "bag", {"/usbl/fix": regular(1, 5), "/dvl": regular(10, 5),
                                 "/imu": regular(10, 5)})
    with pytest.raises(ScenarioError, match="^fix.max_age_s: must be a number > 0 and <= 1e"):
        replay_mod.read_topics(topics_file(tmp_path, fix_age="1e308"))
    (tmp_path / "bag" / "metadata.yaml").write_bytes(os.urandom(64) + b"\xff\xfe")
    with pytest.raises(ScenarioError, match="metadata.yaml: not a UTF-8 text file"):
        replay_mod.replay(tmp_path / "bag", replay_mod.read_topics(topics_file(tmp_path)),
                          load_scenario("paper-3"))
