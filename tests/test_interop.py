"""ROS 2 bags out (export) and in (replay): frames, an independent reader, the round trip
simulated run -> bag -> replay -> the simulator's logged commands, gaps, campaigns, CLI."""

import dataclasses
import json
import pathlib

import numpy as np
import pytest

pytest.importorskip("rosbags")

from mcap_ros2.reader import read_ros2_messages  # noqa: E402  (an independent reader)
from scipy.spatial.transform import Rotation  # noqa: E402

from usbl_homing.cli import main  # noqa: E402
from usbl_homing.io.interop.replay import read_topics, replay  # noqa: E402
from usbl_homing.io.interop.rosbag import TOPICS, export_rosbag2  # noqa: E402
from usbl_homing.io.output import read_csv, write_run  # noqa: E402
from usbl_homing.engine.runner import simulate  # noqa: E402
from usbl_homing.scenario import ScenarioError  # noqa: E402

from conftest import variant  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOPICS_TOML = ROOT / "examples" / "replay-topics.toml"
Z = ("z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z")
TAU = ("tau_u", "tau_p", "tau_q", "tau_r")


SAMPLED_PAPER1 = (ROOT / "src/usbl_homing/scenarios/paper-1.toml").read_text().replace(
    'mode = "continuous"', 'mode = "sampled"').replace("control_period_s = 0.01",
                                                       "control_period_s = 0.1")


def sampled_every_period(name, **changes):
    """A noise-free sampled variant that logs every control period, so the logged states are
    exactly what the law measured at each instant."""
    base = variant(name, mode="sampled", control_period=0.1, **changes)
    return dataclasses.replace(base, log_every=base.control_steps)


def exported(tmp, sc):
    traj = simulate(sc)
    write_run(tmp / "run", traj, plots=False)
    export_rosbag2(tmp / "run", tmp / "bag", scenario=None if sc.name.startswith("paper")
                   else sc)
    return traj, tmp / "bag"


def as_array(rows, names):
    return np.array([[r[n] for n in names] for r in rows], float)


@pytest.fixture(scope="module")
def paper1_bag(tmp_path_factory):
    sc = sampled_every_period("paper-1")
    traj, bag = exported(tmp_path_factory.mktemp("p1"), sc)
    return sc, traj, bag


def test_round_trip_paper1_gives_the_logged_commands(paper1_bag):
    """Simulated run -> bag -> replay through the step API: τ, z, V2 and the range equal the
    simulator's log (float64 messages: to rounding), and the law decides arrival at the
    instant the simulator stopped."""
    sc, traj, bag = paper1_bag
    rows, summary = replay(bag, read_topics(TOPICS_TOML), sc)
    assert traj.reached and len(rows) == traj.data.shape[0] == 4583
    assert summary["commanded"] == summary["fixes_used"] == 4583
    assert summary["missing"] == {} and summary["stale"] == {}
    ref = traj.columns(*TAU, *Z, "V2", "rho")
    got = as_array(rows, TAU + Z + ("V2", "rho"))
    scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
    assert (np.abs(got - ref) / scale).max() < 1e-9
    # the recorded command is copied beside, exactly (float64 in the CDR messages)
    np.testing.assert_array_equal(as_array(rows, [f"recorded_{c}" for c in TAU]),
                                  traj.columns(*TAU))
    assert summary["arrival_decided_at_s"] == pytest.approx(traj["t"][-1], abs=1e-9)
    assert [r["arrived"] for r in rows].index(1) == len(rows) - 1


def test_round_trip_with_the_observer(tmp_path):
    """paper-2 (current [0, -1, 0] m/s, observer (25) in the loop): the replayed observer
    gives the logged v̂_c and commands."""
    sc = sampled_every_period("paper-2", t_max=60.0)
    traj, bag = exported(tmp_path, sc)
    rows, _ = replay(bag, read_topics(TOPICS_TOML), sc)
    ref = traj.columns(*TAU, "vc_hat_n", "vc_hat_e", "vc_hat_d")
    got = as_array(rows, TAU + ("vc_hat_n", "vc_hat_e", "vc_hat_d"))
    scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
    assert (np.abs(got - ref) / scale).max() < 1e-9
    assert abs(traj["vc_hat_e"][-1] + 1.0) < 0.05  # the observer did converge


def test_round_trip_with_fixes_at_1hz_predicts_between_them(tmp_path):
    """Pings every 1 s, law at 10 Hz (paper-2 with the observer): the bag's /usbl/fix holds
    only the fresh fixes (log column fix_fresh), so the replay runs on its prediction in
    between exactly as the simulator did."""
    base = sampled_every_period("paper-2", t_max=40.0)
    sc = dataclasses.replace(base, realism=dataclasses.replace(base.realism, ping_period=1.0))
    traj, bag = exported(tmp_path, sc)
    rows, summary = replay(bag, read_topics(TOPICS_TOML), sc)
    assert summary["fixes_used"] == int(traj["fix_fresh"].sum()) == 41
    np.testing.assert_array_equal([r["fix_fresh"] for r in rows], traj["fix_fresh"])
    ref = traj.columns(*TAU, "e_x", "e_y", "e_z", "rho")
    got = as_array(rows, TAU + ("e_x", "e_y", "e_z", "rho"))
    scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
    assert (np.abs(got - ref) / scale).max() < 1e-9


def test_bag_read_by_an_independent_reader_has_the_documented_topics_and_frames(paper1_bag):
    sc, traj, bag = paper1_bag
    run = read_csv(bag.parent / "run" / "run.csv")
    seen, msgs, static = {}, {"/odom": [], "/ned/odom": [], "/imu": [], "/tf": []}, None
    for m in read_ros2_messages(next(bag.glob("*.mcap"))):
        seen.setdefault(m.channel.topic, m.schema.name)
        if m.channel.topic in msgs:
            msgs[m.channel.topic].append(m.ros_msg)
        elif m.channel.topic == "/tf_static":
            static = m.ros_msg
            assert "durability: 1" in m.channel.metadata["offered_qos_profiles"]  # latched
    assert seen == {t: kind for t, kind, _, _ in TOPICS}
    k = 100
    stamp = round(run["t"][k] * 1e9)
    # The paper's frames on /ned/odom: NED position, FRD twist, body-to-NED attitude.
    o = msgs["/ned/odom"][k]
    assert (o.header.frame_id, o.child_frame_id) == ("odom_ned", "base_link_frd")
    assert o.header.stamp.sec * 10**9 + o.header.stamp.nanosec == stamp
    assert [o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z] == [
        run["x"][k], run["y"][k], run["z"][k]]
    assert o.twist.twist.linear.x == run["u"][k] and o.twist.twist.angular.z == run["r"][k]
    q = o.pose.pose.orientation
    np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler("ZYX")[::-1],
                               [run["roll"][k], run["pitch"][k], run["yaw"][k]], atol=1e-12)
    # REP-105 / REP-145 on /odom, /imu and /tf: ENU world, FLU body. The expected attitude
    # from the log's Euler angles and the two axis permutations written out.
    R_ned_frd = Rotation.from_euler("ZYX", [run["yaw"][k], run["pitch"][k],
                                            run["roll"][k]]).as_matrix()
    P_enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    P_frd_flu = np.diag([1.0, -1.0, -1.0])
    R_enu_flu = P_enu_ned @ R_ned_frd @ P_frd_flu
    o, imu, tf = msgs["/odom"][k], msgs["/imu"][k], msgs["/tf"][k].transforms[0]
    assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_link")
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    assert imu.header.frame_id == "base_link"
    for q in (o.pose.pose.orientation, imu.orientation, tf.transform.rotation):
        np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(),
                                   R_enu_flu, atol=1e-12)
    p = o.pose.pose.position
    assert [p.x, p.y, p.z] == [run["y"][k], run["x"][k], -run["z"][k]]  # east, north, up
    assert (o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.linear.z) == (
        run["u"][k], -run["v"][k], -run["w"][k])
    w = imu.angular_velocity
    assert (w.x, w.y, w.z) == (run["p"][k], -run["q"][k], -run["r"][k])
    # The fixed transforms: a tree map -> odom -> base_link with the NED / FRD frames under
    # it; NED seen from ENU (north -> y, down -> -z) and FRD from FLU.
    frames = {(t.header.frame_id, t.child_frame_id): t.transform.rotation
              for t in static.transforms}
    parents = [child for _, child in frames] + ["base_link"]  # /tf gives odom -> base_link
    assert len(parents) == len(set(parents))  # one parent per frame: a tree
    r = frames[("map", "odom")]
    assert (r.x, r.y, r.z, r.w) == (0.0, 0.0, 0.0, 1.0)  # a simulator has no drift
    for parent, child in (("map", "map_ned"), ("odom", "odom_ned")):
        r = frames[(parent, child)]
        enu = Rotation.from_quat([r.x, r.y, r.z, r.w])
        np.testing.assert_allclose(enu.as_matrix(), P_enu_ned, atol=1e-15)
    r = frames[("base_link", "base_link_frd")]
    np.testing.assert_allclose(Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix(),
                               P_frd_flu, atol=1e-15)


def _filtered_bag(src, dst, keep):
    """A copy of bag ``src`` with only the messages ``keep(topic, t_seconds)`` accepts."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from usbl_homing.io.interop.rosbag import typestore

    ts = typestore()
    with Reader(src) as r, Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts)
                 for c in r.connections}
        for c, ns, raw in r.messages():
            if keep(c.topic, ns * 1e-9):
                w.write(conns[c.id], ns, raw)


def test_gaps_are_reported_not_invented(paper1_bag, tmp_path):
    """Fixes at 1 Hz and none before t = 1 s, the DVL silent from 5 s to 8 s: the first
    instants are 'missing:fix' without command; between fixes the law predicts (fix age
    grows, fix_fresh = 0); past the DVL's max_age (1 s) instants are 'stale:dvl' without
    command, and the law restarts at the first fix after the DVL is back."""
    sc, traj, bag = paper1_bag

    def keep(topic, t):
        if topic == "/usbl/fix":
            return t >= 1.0 and abs(t - round(t)) < 1e-6 and t < 20
        if topic == "/dvl/velocity_water":
            return not (5.0 <= t < 8.0) and t < 20
        return t < 20

    _filtered_bag(bag, tmp_path / "gappy", keep)
    rows, summary = replay(tmp_path / "gappy", read_topics(TOPICS_TOML), sc)
    by_t = {round(r["t"], 6): r for r in rows}
    assert by_t[0.5]["status"].startswith("missing:fix") and by_t[0.5]["commanded"] == 0
    assert by_t[1.0]["commanded"] == 1 and by_t[1.0]["fix_fresh"] == 1
    assert by_t[1.5]["fix_fresh"] == 0 and by_t[1.5]["fix_age_s"] == pytest.approx(0.5)
    assert by_t[5.5]["commanded"] == 1 and by_t[5.5]["dvl_age_s"] == pytest.approx(0.6)
    stale = [t for t, r in by_t.items() if "stale:dvl" in r["status"]]
    assert min(stale) == pytest.approx(6.0, abs=1e-6) and max(stale) == pytest.approx(7.9)
    assert all(by_t[t]["commanded"] == 0 for t in stale)
    assert by_t[8.0]["commanded"] == 1 and by_t[8.0]["fix_fresh"] == 1  # restart on a fix
    assert summary["restarts"] == 1 and summary["stale"]["dvl"] == len(stale)
    assert summary["missing"]["fix"] == 10
    # Between fixes the prediction stays close to the truth (the plant moved on its own).
    for t in (1.5, 3.7, 9.9):
        k = int(round(t / 0.1))
        assert by_t[t]["rho"] == pytest.approx(traj["rho"][k], rel=1e-3)


def test_topics_file_errors_name_the_field(tmp_path, paper1_bag):
    sc, _, bag = paper1_bag
    text = TOPICS_TOML.read_text()
    cases = {
        'type = "sensor_msgs/msg/Imu"': ("imu.type", 'type = "geometry_msgs/msg/PoseStamped"'),
        "max_age_s = 1.0": ("dvl.max_age_s", "max_age_s = -1.0"),
        'topic = "/imu"': ("imu.topic", 'topic = "imu"'),
    }
    for old, (field, new) in cases.items():
        p = tmp_path / f"{field}.toml"
        p.write_text(text.replace(old, new, 1))
        with pytest.raises(ScenarioError, match=f"^{field}:"):
            read_topics(p)
    p = tmp_path / "absent.toml"
    p.write_text(text.replace('topic = "/imu"', 'topic = "/imu/data"'))
    with pytest.raises(ScenarioError, match=r"^imu.topic: /imu/data is not in the bag"):
        replay(bag, read_topics(p), sc)


def test_cli_export_and_replay(tmp_path, paper1_bag, capsys):
    _, _, bag = paper1_bag
    run_dir = bag.parent / "run"
    assert main(["export", str(run_dir), "--format", "rosbag2", "--out",
                 str(tmp_path / "b")]) == 0
    sampled = tmp_path / "paper-1-sampled.toml"
    sampled.write_text(SAMPLED_PAPER1)
    assert main(["replay", str(tmp_path / "b"), "--topics", str(TOPICS_TOML), "--scenario",
                 str(sampled), "--out", str(tmp_path / "r")]) == 0
    out = json.loads((tmp_path / "r" / "replay.json").read_text())
    assert out["instants"] == out["commanded"] == 4583
    # the replay's own bag, beside the recorded one: its command is the replay.csv's
    csv_rows = np.genfromtxt(tmp_path / "r" / "replay.csv", delimiter=",", names=True,
                             dtype=None, encoding=None)
    wrench = [m.ros_msg.wrench for m in read_ros2_messages(
        next((tmp_path / "r" / "replay_bag").glob("*.mcap")), topics=["/replay/cmd_wrench"])]
    assert len(wrench) == len(csv_rows) == 4583
    assert [w.torque.y for w in wrench[:50]] == list(csv_rows["tau_q"][:50])
    capsys.readouterr()
    for argv in (["export", str(run_dir), "--format", "rosbag2", "--out", str(tmp_path / "b")],
                 ["export", str(tmp_path), "--format", "rosbag2", "--out", str(tmp_path / "c")],
                 ["replay", str(run_dir), "--topics", str(TOPICS_TOML), "--scenario",
                  "paper-1", "--out", str(tmp_path / "r2")],
                 ["replay", str(tmp_path / "b"), "--topics", str(tmp_path / "none.toml"),
                  "--scenario", "paper-1", "--out", str(tmp_path / "r2")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("usbl-homing: error: ") and err.count("\n") == 1, err


def test_campaign_logged_runs_export_one_namespace_each(tmp_path):
    from usbl_homing.campaigns.campaign import run_campaign, write_campaign

    text = SAMPLED_PAPER1.replace("t_max_s = 1500.0", "t_max_s = 10.0")
    (tmp_path / "fixed.toml").write_text(text.replace(  # no drawn target, not paper-1's
        "position_ned_m = [500.0, 500.0, 500.0]", "position_ned_m = [450.0, 520.0, 480.0]"))
    text += '\n[random]\ntarget_position_ned_m = { uniform = [[400, 400, 400], [600, 600, 600]] }\n'
    (tmp_path / "c.toml").write_text(text)
    res = run_campaign(str(tmp_path / "c.toml"), 2, seed=3, workers=1, log_period=1.0,
                       progress=False)
    write_campaign(tmp_path / "camp", res, plots=False)
    export_rosbag2(tmp_path / "camp", tmp_path / "bag")
    msgs = {}
    for m in read_ros2_messages(next((tmp_path / "bag").glob("*.mcap"))):
        msgs.setdefault(m.channel.topic, []).append(m.ros_msg)
    for k in (0, 1):
        log = read_csv(tmp_path / "camp" / "runs" / f"run-{k}.csv")
        odom = msgs[f"/run_{k:04d}/odom"]
        assert len(odom) == len(log["t"]) == 11
        assert odom[-1].pose.pose.position.y == log["x"][-1]  # ENU: north is y
        assert (odom[0].header.frame_id, odom[0].child_frame_id) == (
            f"run_{k:04d}/odom", f"run_{k:04d}/base_link")
        assert msgs[f"/run_{k:04d}/ned/odom"][-1].pose.pose.position.x == log["x"][-1]
        drawn = [res.rows[k][f"target_position_ned_m_{i}"] for i in range(3)]
        p = msgs[f"/run_{k:04d}/transponder"][0].point
        assert [p.x, p.y, p.z] == drawn
    # a campaign without a drawn target: the transponder of its own (saved) scenario
    res = run_campaign(str(tmp_path / "fixed.toml"), 1, seed=3, workers=1, log_period=1.0,
                       progress=False, out_dir=tmp_path / "camp2")
    write_campaign(tmp_path / "camp2", res, plots=False)
    export_rosbag2(tmp_path / "camp2", tmp_path / "bag2")
    p = next(m.ros_msg.point for m in read_ros2_messages(
        next((tmp_path / "bag2").glob("*.mcap")), topics=["/run_0000/transponder"]))
    assert [p.x, p.y, p.z] == [450.0, 520.0, 480.0]


def test_the_docs_topic_tables_are_the_code_s():
    from usbl_homing.io.interop.replay import REPLAY_TOPICS

    doc = (ROOT / "docs" / "interop.md").read_text()
    for topic, kind, frame, _ in TOPICS + REPLAY_TOPICS:
        line = next(x for x in doc.splitlines() if x.startswith(f"| `{topic}` |"))
        assert f"`{kind}`" in line and frame.split(" ")[0] in line


def test_export_refuses_a_log_without_the_needed_columns_and_leaves_no_bag(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "run.csv").write_text("t,x,y,z\n0,0,0,50\n0.1,0.2,0,50\n")
    with pytest.raises(ScenarioError, match=r"^RUN_DIR: .* lacks the columns qw, qx"):
        export_rosbag2(tmp_path / "run", tmp_path / "bag", scenario="paper-1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_replay_of_bearing_elevation_and_array_frame_fixes_with_a_lever_arm(tmp_path):
    """The array on the nose (mount [2.5, 0.3, -0.2] m): the exported body-frame fixes are
    rewritten as a USBL would send them, about the array's centre, once as bearing,
    elevation and range (Float64MultiArray) and once as a PointStamped in the array frame.
    Both replays add the lever arm back and give the logged commands."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from usbl_homing.io.interop.rosbag import _Messages, typestore
    from usbl_homing.model.usbl import ReceiverArray

    mount = np.array([2.5, 0.3, -0.2])
    base = sampled_every_period("paper-1", t_max=30.0)
    sc = dataclasses.replace(base, array=ReceiverArray(base.array.receivers_m, mount))
    traj, bag = exported(tmp_path, sc)
    ts = typestore()
    mk = _Messages(ts)
    with Reader(bag) as r, Writer(tmp_path / "usbl", version=8,
                                  storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts)
                 for c in r.connections}
        angles = w.add_connection("/usbl/bearing", "std_msgs/msg/Float64MultiArray",
                                  typestore=ts)
        local = w.add_connection("/usbl/array_fix", "geometry_msgs/msg/PointStamped",
                                 typestore=ts)
        for c, ns, raw in r.messages():
            w.write(conns[c.id], ns, raw)
            if c.topic != "/usbl/fix":
                continue
            p = ts.deserialize_cdr(raw, c.msgtype).point
            e_a = np.array([p.x, p.y, p.z]) - mount
            rho = np.linalg.norm(e_a)
            m = mk.multiarray([np.arctan2(e_a[1], e_a[0]), np.arcsin(e_a[2] / rho), rho],
                              ("bearing_rad", "elevation_rad", "range_m"))
            w.write(angles, ns, ts.serialize_cdr(m, m.__msgtype__))
            w.write(local, ns, ts.serialize_cdr(mk.point_stamped(ns, "usbl_frd", e_a),
                                                "geometry_msgs/msg/PointStamped"))
    text = TOPICS_TOML.read_text()
    by_angles = tmp_path / "angles.toml"
    point = 'topic = "/usbl/fix"\ntype = "geometry_msgs/msg/PointStamped"'
    array = 'topic = "/usbl/bearing"\ntype = "std_msgs/msg/Float64MultiArray"'
    by_angles.write_text(text.replace(point, array).replace('frame = "body" ', '# '))
    in_array = tmp_path / "array.toml"
    in_array.write_text(text.replace('topic = "/usbl/fix"', 'topic = "/usbl/array_fix"')
                        .replace('frame = "body"', 'frame = "array"'))
    ref = traj.columns(*TAU, "rho")
    scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
    for topics in (by_angles, in_array):
        rows, summary = replay(tmp_path / "usbl", read_topics(topics), sc)
        assert summary["commanded"] == len(ref) == 301
        assert (np.abs(as_array(rows, TAU + ("rho",)) - ref) / scale).max() < 1e-9


def test_export_refuses_a_scenario_whose_transponder_is_not_the_runs(paper1_bag, tmp_path):
    """A wrong --scenario (here paper-1 with the transponder moved by 1 m): the log's true
    range disagrees with its transponder, so the export refuses instead of drawing it wrong."""
    run_dir = paper1_bag[2].parent / "run"
    moved = tmp_path / "moved.toml"
    moved.write_text(SAMPLED_PAPER1.replace("position_ned_m = [500.0, 500.0, 500.0]",
                                            "position_ned_m = [501.0, 500.0, 500.0]"))
    with pytest.raises(ScenarioError, match=r"^--scenario: the transponder \[501.0, 500.0, "
                                            r"500.0\] of the scenario .* does not match"):
        export_rosbag2(run_dir, tmp_path / "bag", scenario=str(moved))
    assert not (tmp_path / "bag").exists()
    moved.write_text(SAMPLED_PAPER1)
    assert export_rosbag2(run_dir, tmp_path / "bag", scenario=str(moved)) > 0
