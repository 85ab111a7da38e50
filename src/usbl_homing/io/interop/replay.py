"""Recorded sensor data through the step API: what the law would have commanded.

Inputs (a small TOML, see ``read_topics``) arrive at their own rates and with gaps. The law
runs at the scenario's control period on the latest sample of each input, as the simulator's
sampled mode does: a fix newer than the last instant is used (brought forward by its age,
eq. 24 kinematics), otherwise the law runs on its prediction ê. A DVL or IMU sample that is
missing or older than its ``max_age_s`` is reported and that instant gets no command (nothing
is invented); the controller restarts (``reset``) at the next instant with a fresh fix.
"""

import json
from pathlib import Path

import numpy as np

from ...controller import HomingController, Measurement
from ...rotations import quat_to_rotmat
from ...scenario import ScenarioError, _read_text, parse_toml
from .rosbag import (BODY_FRD, ERROR_LABELS, WORLD_NED, _Messages, flu_from_frd,
                     ned_frd_from_enu_flu, read_messages, stamp_ns, typestore)

# input -> {type: extractor}; every extractor returns a float vector.
POINT = "geometry_msgs/msg/PointStamped"
MULTIARRAY = "std_msgs/msg/Float64MultiArray"
TWIST = "geometry_msgs/msg/TwistStamped"
IMU = "sensor_msgs/msg/Imu"
VECTOR = "geometry_msgs/msg/Vector3Stamped"
WRENCH = "geometry_msgs/msg/WrenchStamped"


def _xyz(v):
    return [v.x, v.y, v.z]


EXTRACT = {
    "fix": {POINT: lambda m: _xyz(m.point),
            MULTIARRAY: lambda m: list(m.data[:3])},  # [bearing_rad, elevation_rad, range_m]
    "dvl": {TWIST: lambda m: _xyz(m.twist.linear)},
    "imu": {IMU: lambda m: [m.orientation.w, m.orientation.x, m.orientation.y,
                            m.orientation.z] + _xyz(m.angular_velocity)},
    "current": {VECTOR: lambda m: _xyz(m.vector)},
    "recorded_command": {WRENCH: lambda m: [m.wrench.force.x] + _xyz(m.wrench.torque)},
}
REQUIRED = ("fix", "dvl", "imu")
SIZES = {"fix": 3, "dvl": 3, "imu": 7, "current": 3, "recorded_command": 4}
FIX_ANGLES = "bearing_rad, elevation_rad, range_m; or x, y, z"
MAX_AGE_S = 1e7  # s: simulation.t_max_s's bound
TIME_SLACK_S = 60.0  # s: how far outside the common span a sample may lie, at least
MAX_INSTANTS = 1_000_000  # control instants per replay (one row each, kept in memory)
DEFAULT_MAX_AGE_S = {"fix": 10.0, "dvl": 1.0, "imu": 1.0, "current": 60.0,
                     "recorded_command": 1.0}
KEYS = ("topic", "type", "max_age_s", "frame")
# the inputs with a frame choice, the default first: a fix about the body origin or the
# array's centre; an IMU in the paper's frames (FRD body in NED) or REP-145's (FLU in ENU)
FRAMES = {"fix": ("body", "array"), "imu": ("ned", "enu")}


def read_topics(path):
    """The replay's topic map: one table per input, ``topic`` and ``type`` (one of EXTRACT's),
    optional ``max_age_s``; ``[fix] frame`` = "body" (e about the body origin, default) or
    "array" (about the array's acoustic centre: the scenario's mount is added). Tables:
    fix, dvl, imu (required), current (NED; needed when the scenario's law is told the
    current), recorded_command (copied beside the law's)."""
    if not Path(path).is_file():
        raise ScenarioError(f"--topics: {path} is not a file")
    data = parse_toml(_read_text(Path(path), f"--topics: {path}"), f"--topics: {path}")
    out = {}
    for name, table in data.items():
        if name not in EXTRACT:
            raise ScenarioError(f"{name}: unknown input; allowed: {', '.join(EXTRACT)}")
        if not isinstance(table, dict):
            raise ScenarioError(f"{name}: must be a table with topic and type")
        for key in table:
            if key not in KEYS or (key == "frame" and name not in FRAMES):
                raise ScenarioError(f"{name}.{key}: unknown key")
        if not isinstance(table.get("topic"), str) or not table["topic"].startswith("/"):
            raise ScenarioError(f"{name}.topic: must be a topic name starting with '/'")
        kind = table.get("type")
        if kind not in EXTRACT[name]:
            raise ScenarioError(f"{name}.type: must be one of {', '.join(EXTRACT[name])}, got "
                                f"{kind!r:.80}")
        age = table.get("max_age_s", DEFAULT_MAX_AGE_S[name])
        if isinstance(age, bool) or not isinstance(age, (int, float)) or not (
                np.isfinite(age) and 0 < age <= MAX_AGE_S):
            raise ScenarioError(f"{name}.max_age_s: must be a number > 0 and <= {MAX_AGE_S:g} "
                                f"(s), got {age!r:.80}")
        allowed = FRAMES.get(name, (None,))
        frame = table.get("frame", allowed[0])
        if frame not in allowed:
            raise ScenarioError(f"{name}.frame: must be "
                                f"{' or '.join(repr(f) for f in allowed)}, got {frame!r:.80}")
        out[name] = {"topic": table["topic"], "type": kind, "max_age_s": float(age),
                     "frame": frame}
    for name in REQUIRED:
        if name not in out:
            raise ScenarioError(f"{name}: missing table (topic and type of the {name} input)")
    return out


class _Stream:
    """One input's samples, sorted by header stamp (ns)."""

    def __init__(self, name, spec, msgtype, records):
        if msgtype != spec["type"]:
            raise ScenarioError(f"{name}.type: the bag's {spec['topic']} is {msgtype}, not "
                                f"{spec['type']}")
        get = EXTRACT[name][spec["type"]]
        # header stamps (sensor time); a type without a header (Float64MultiArray): the
        # bag's receive time
        rows = sorted((stamp_ns(m) if hasattr(m, "header") else ns, get(m))
                      for ns, m in records)
        for t, v in rows:
            if len(v) != SIZES[name]:
                raise ScenarioError(
                    f"{name}.topic: the {spec['type']} message on {spec['topic']} at t = "
                    f"{t * 1e-9:.9g} s has {len(v)} elements; it needs {SIZES[name]} "
                    f"({FIX_ANGLES if name == 'fix' else 'x, y, z'})")
        self.name = name
        self.stamps = np.array([r[0] for r in rows], dtype=np.int64)
        self.values = np.array([r[1] for r in rows], dtype=float).reshape(len(rows), -1)
        if name == "imu" and spec.get("frame") == "enu":  # REP-145 -> the law's NED / FRD
            for v in self.values:
                v[0:4] = ned_frd_from_enu_flu(v[0:4])
                v[4:7] = flu_from_frd(v[4:7])
        self.max_age_ns = int(round(spec["max_age_s"] * 1e9))

    def latest(self, ns):
        """Index of the newest sample stamped at or before ``ns`` (-1: none yet)."""
        return int(np.searchsorted(self.stamps, ns, side="right")) - 1


def _span_text(streams, topics):
    return "; ".join(f"{name} {topics[name]['topic']} {st.stamps[0] * 1e-9:.6f} to "
                     f"{st.stamps[-1] * 1e-9:.6f} s" for name, st in streams.items()
                     if st.stamps.size)


def check_time_base(streams, topics, period_ns):
    """The replay's window [start, end] (ns): from the first to the last sample of the
    required inputs, after checking that every input's stamps share one time base. Refused,
    naming the topics and their spans, before any stepping: inputs whose spans do not
    overlap (a header stamp 0 beside epoch time, two clocks), a sample farther outside the
    common span than that span's length (at least TIME_SLACK_S: one stamp far off), and a
    window of more than MAX_INSTANTS control instants."""
    present = {n: st for n, st in streams.items() if st.stamps.size}
    lo = max(int(st.stamps[0]) for st in present.values())
    hi = min(int(st.stamps[-1]) for st in present.values())
    spans = _span_text(present, topics)
    if lo > hi:
        raise ScenarioError(f"replay: the inputs' time stamps do not overlap ({spans}): they "
                            "are not on one clock (a header stamp 0 beside epoch time?); "
                            "replay needs every input on the bag's time base")
    slack = max(hi - lo, int(TIME_SLACK_S * 1e9))
    for name, st in present.items():
        early, late = lo - int(st.stamps[0]), int(st.stamps[-1]) - hi
        if early > slack or late > slack:
            side = (f"{early * 1e-9:.6g} s before" if early > slack
                    else f"{late * 1e-9:.6g} s after")
            raise ScenarioError(
                f"{name}.topic: {topics[name]['topic']} has a sample {side} the span all "
                f"inputs share ({lo * 1e-9:.6f} to {hi * 1e-9:.6f} s; {spans}): a stamp off "
                "the common time base; fix or drop it")
    start = min(int(streams[n].stamps[0]) for n in REQUIRED)
    end = max(int(streams[n].stamps[-1]) for n in REQUIRED)
    instants = (end - start) // period_ns + 1
    if instants > MAX_INSTANTS:
        raise ScenarioError(f"replay: the inputs span {(end - start) * 1e-9:.6g} s, "
                            f"{instants} control instants at {period_ns * 1e-9:g} s (at most "
                            f"{MAX_INSTANTS:g}); replay a shorter bag or use a scenario with a "
                            "longer control period")
    return start, end


def replay(bag, topics, sc):
    """Run scenario ``sc``'s law over the recorded inputs ``topics`` (from ``read_topics``)
    in ``bag``. Returns (rows, summary): one dict per control instant and the counts."""
    streams = {}
    try:
        recorded = read_messages(bag, {s["topic"] for s in topics.values()})
    except FileNotFoundError as exc:
        raise ScenarioError(f"BAG: {bag} is not a rosbag2 directory ({exc})") from None
    for name, spec in topics.items():
        if spec["topic"] not in recorded:
            raise ScenarioError(f"{name}.topic: {spec['topic']} is not in the bag")
        msgtype, records = recorded[spec["topic"]]
        streams[name] = _Stream(name, spec, msgtype, records)
    if sc.current_mode == "known" and "current" not in streams:
        raise ScenarioError("current: the scenario's law is told the current "
                            "(controller.current = 'known'); map a current topic")
    for name in REQUIRED:
        if streams[name].stamps.size == 0:
            raise ScenarioError(f"{name}.topic: {topics[name]['topic']} has no messages")
    period_ns = int(round(sc.control_period * 1e9))
    start, end = check_time_base(streams, topics, period_ns)
    ctl = HomingController.from_scenario(sc)
    mount = np.asarray(sc.array.mount_m, float)
    fix_mode = topics["fix"]["type"]
    fix_in_array = topics["fix"]["frame"] == "array"
    rows = []
    counts = {"instants": 0, "commanded": 0, "restarts": 0, "fixes_used": 0, "refused": 0,
              "missing": {}, "stale": {}}
    last_fix = -1
    running = False
    arrival = None
    k = 0
    while start + k * period_ns <= end:
        ns = start + k * period_ns
        k += 1
        counts["instants"] += 1
        row = {"t": ns * 1e-9}
        idx, problems = {}, []
        for name, st in streams.items():
            i = st.latest(ns)
            idx[name] = i
            age = (ns - int(st.stamps[i])) * 1e-9 if i >= 0 else None
            if name != "recorded_command":
                row[f"{name}_age_s"] = age
            if i < 0:
                if name != "recorded_command":
                    problems.append(f"missing:{name}")
            elif ns - st.stamps[i] > st.max_age_ns and name != "recorded_command":
                problems.append(f"stale:{name}")
        fresh = idx["fix"] > last_fix
        # a missing fix, DVL or IMU stops the law; a stale fix does not (it predicts), and a
        # current only matters to a law told the current
        blocking = [p for p in problems if p == "missing:fix" or p.endswith((":dvl", ":imu"))
                    or (p.endswith(":current") and sc.current_mode == "known")]
        if not running and not fresh:
            blocking.append("waiting:fix")  # (re)start needs a fix
        for p in problems:
            kind, name = p.split(":")
            counts[kind].setdefault(name, 0)
            counts[kind][name] += 1
        row["status"] = ";".join(problems) if problems else "ok"
        if "recorded_command" in streams and idx["recorded_command"] >= 0:
            rec = streams["recorded_command"].values[idx["recorded_command"]]
            for a, x in zip("upqr", rec):
                row[f"recorded_tau_{a}"] = x
        dvl = streams["dvl"].values[idx["dvl"]] if idx["dvl"] >= 0 else None
        imu = streams["imu"].values[idx["imu"]] if idx["imu"] >= 0 else None
        if dvl is not None and imu is not None:
            row.update(zip(("ur", "vr", "wr"), dvl))
            row.update(zip(("qw", "qx", "qy", "qz", "p", "q", "r"), imu))
        if blocking:
            if running:
                counts["restarts"] += 1
            running = False
            ctl.reset()
            row["status"] = ";".join(dict.fromkeys(problems + blocking))
            row["commanded"] = 0
            rows.append(row)
            continue
        current = None
        if sc.current_mode == "known":
            current = streams["current"].values[idx["current"]]
        e = None
        age = 0.0
        if fresh:
            raw = streams["fix"].values[idx["fix"]]
            age = (ns - int(streams["fix"].stamps[idx["fix"]])) * 1e-9
            last_fix = idx["fix"]
        try:
            if fresh and fix_mode == MULTIARRAY:  # bearing, elevation, range: array frame
                e = ctl.measurement_from_bearing_elevation(
                    raw[0], raw[1], raw[2], dvl, imu[4:7], imu[0:4]).position_body_m
            elif fresh:
                e = raw + mount if fix_in_array else raw
            m = Measurement.from_fix(e, dvl, imu[4:7], imu[0:4], current, age)
            cmd = ctl.step(m, sc.control_period)
        except ValueError as exc:  # a recorded sample the law refuses: reported, skipped
            counts["refused"] += 1
            row["status"] = f"refused:{exc}"
            row["commanded"] = 0
            running = False
            ctl.reset()
            rows.append(row)
            continue
        running = True
        counts["commanded"] += 1
        counts["fixes_used"] += int(fresh)
        R = quat_to_rotmat(imu[0:4])
        vc_ned = R @ cmd.current_estimate_body_mps  # v̂_c before the guard (the log's vc_hat)
        row.update({"commanded": 1, "fix_fresh": int(fresh),
                    **{f"tau_{a}": x for a, x in zip("upqr", cmd.tau)},
                    **{f"clipped_{a}": int(x) for a, x in zip("upqr", cmd.clipped)},
                    **dict(zip(("z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z"),
                               cmd.z)),
                    "V2": cmd.V2, "rho": cmd.range_m,
                    **dict(zip(("e_x", "e_y", "e_z"), cmd.position_body_m)),
                    **dict(zip(("vc_hat_n", "vc_hat_e", "vc_hat_d"), vc_ned)),
                    "guarded": int(cmd.current_guarded),
                    "arrived": int(cmd.range_m < sc.stop_radius)})
        if arrival is None and ctl.believes_arrived:  # the vehicle's stop rule (fresh fixes)
            arrival = ns * 1e-9
        rows.append(row)
    summary = {"scenario": sc.name, "control_period_s": sc.control_period,
               "stop_radius_m": sc.stop_radius, "t_start_s": start * 1e-9,
               "t_end_s": end * 1e-9, **counts, "arrival_decided_at_s": arrival}
    return rows, summary


COLUMN_ORDER = ("t", "status", "commanded", "fix_fresh", "fix_age_s", "dvl_age_s",
                "imu_age_s", "current_age_s", "tau_u", "tau_p", "tau_q", "tau_r",
                "clipped_u", "clipped_p", "clipped_q", "clipped_r", "z1", "z2", "z3_x", "z3_y",
                "z3_z", "z4_x", "z4_y", "z4_z", "V2", "rho", "e_x", "e_y", "e_z", "vc_hat_n",
                "vc_hat_e", "vc_hat_d", "guarded", "arrived", "recorded_tau_u",
                "recorded_tau_p", "recorded_tau_q", "recorded_tau_r", "ur", "vr", "wr", "qw",
                "qx", "qy", "qz", "p", "q", "r")


def write_replay(out_dir, rows, summary):
    """DIR/replay.csv (one row per control instant; empty cells where an instant got no
    command or an input was missing), DIR/replay.json (the counts) and DIR/replay_bag,
    written into a temporary directory beside DIR and renamed into place (the output
    contract of ``outdir``: a DIR holding files this package did not write is refused)."""
    import csv

    from ..outdir import check_place, staged_dir
    from ..output import write_json

    out = check_place(out_dir, what="a replay", kind="replay")
    present = [c for c in COLUMN_ORDER if any(c in r for r in rows)]
    with staged_dir(out, "replay", what="a replay") as tmp:
        with open(tmp / "replay.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(present)
            for r in rows:
                w.writerow(["" if r.get(c) is None else repr(float(r[c]))
                            if isinstance(r[c], (float, np.floating)) else r[c]
                            for c in present])
        write_json(tmp / "replay.json", summary)
        write_replay_bag(tmp / "replay_bag", rows)


REPLAY_TOPICS = (
    ("/replay/cmd_wrench", "geometry_msgs/msg/WrenchStamped", BODY_FRD,
     "what the law would have commanded"),
    ("/replay/homing/errors", "std_msgs/msg/Float64MultiArray", "-", "its z and V2"),
    ("/replay/current/estimate", "geometry_msgs/msg/Vector3Stamped", WORLD_NED,
     "the current it used (v̂_c), NED"),
    ("/replay/target_body", "geometry_msgs/msg/PointStamped", BODY_FRD,
     "the target position it used (fix or prediction)"),
    ("/replay/status", "std_msgs/msg/String", "-",
     "'ok' or the missing / stale inputs of the instant"),
)


def write_replay_bag(path, rows):
    """The replay as a rosbag2 (MCAP) to open beside the recorded bag (same clock): the
    REPLAY_TOPICS, one message per control instant (status at every instant, the rest
    where the law commanded)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():  # never removed: the bag is written where nothing is
        raise ScenarioError(f"--out: {path} exists; the replay's bag is written new")
    ts = typestore()
    mk = _Messages(ts)
    conns = {}
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        def put(topic, msg, ns):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conns[topic], ns, ts.serialize_cdr(msg, msg.__msgtype__))

        for r in rows:
            ns = int(round(r["t"] * 1e9))
            put("/replay/status", mk.T["std_msgs/msg/String"](data=str(r["status"])), ns)
            if not r.get("commanded"):
                continue
            put("/replay/cmd_wrench",
                mk.wrench(ns, BODY_FRD, [r[f"tau_{a}"] for a in "upqr"]), ns)
            put("/replay/homing/errors",
                mk.multiarray([r[n] for n in ERROR_LABELS], ERROR_LABELS), ns)
            put("/replay/current/estimate", mk.vector_stamped(
                ns, WORLD_NED, [r["vc_hat_n"], r["vc_hat_e"], r["vc_hat_d"]]), ns)
            put("/replay/target_body",
                mk.point_stamped(ns, BODY_FRD, [r["e_x"], r["e_y"], r["e_z"]]), ns)
