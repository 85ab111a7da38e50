"""Runs as ROS 2 bags (rosbag2, MCAP storage), written and read with the ``rosbags`` library.

Frames follow REP-105 (``map -> odom -> base_link``; ``map -> odom`` is the identity, as a
simulator has no drift) and REP-145 (``/imu``: the orientation of the FLU body in ENU, FLU
rates), so robot_localization, RViz and Foxglove read ``/odom``, ``/imu`` and ``/tf`` as they
expect. The paper's own frames, NED (``map_ned``, ``odom_ned``) and FRD (``base_link_frd``),
hang under them on ``/tf_static``; the log's NED/FRD odometry and IMU are on ``/ned/odom`` and
``/ned/imu``, and the USBL fix, DVL, commands and currents stay in FRD / NED. Time stamps
are the run's clock (t = 0 s is the bag's epoch 0).
"""

import json
import math
import shutil
from pathlib import Path

import numpy as np

from ...rotations import quat_multiply, quat_to_rotmat
from ...scenario import ScenarioError, _read_text, load_scenario

WORLD_NED = "map_ned"
WORLD_ENU = "map"
ODOM_ENU = "odom"
ODOM_NED = "odom_ned"
BODY_FRD = "base_link_frd"
BODY_FLU = "base_link"

# q (x, y, z, w) of the fixed rotations: NED in ENU (x_E = y_N, y_E = x_N, z_E = -z_N) and
# FRD in FLU (π about x). Each is a rotation by π, so it is its own inverse.
Q_ENU_NED = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
Q_FLU_FRD = (1.0, 0.0, 0.0, 0.0)
_Q_ENU_NED_WXYZ = np.array((Q_ENU_NED[3],) + Q_ENU_NED[:3])
_Q_FLU_FRD_WXYZ = np.array((Q_FLU_FRD[3],) + Q_FLU_FRD[:3])
_IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)


def enu_flu_from_ned_frd(q_wxyz):
    """The attitude of the FLU body in ENU (REP-103/145) from that of the FRD body in NED:
    q_ENU_FLU = q_ENU_NED ⊗ q_NED_FRD ⊗ q_FRD_FLU (both fixed rotations are π turns)."""
    q = quat_multiply(_Q_ENU_NED_WXYZ, np.asarray(q_wxyz, dtype=float))
    return quat_multiply(q, _Q_FLU_FRD_WXYZ)


def ned_frd_from_enu_flu(q_wxyz):
    """The inverse map of ``enu_flu_from_ned_frd`` (the same products: π turns)."""
    return enu_flu_from_ned_frd(q_wxyz)


def flu_from_frd(v):
    """A body vector in FLU from FRD (and back): [x, y, z] -> [x, -y, -z]."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def enu_from_ned(v):
    """A world vector in ENU from NED: [n, e, d] -> [e, n, -d]."""
    return (float(v[1]), float(v[0]), -float(v[2]))


REQUIRED_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "u", "v", "w", "ur", "vr", "wr",
                    "p", "q", "r", "tau_u", "tau_p", "tau_q", "tau_r", "vc_n", "vc_e", "vc_d",
                    "vc_hat_n", "vc_hat_e", "vc_hat_d", "z1", "z2", "z3_x", "z3_y", "z3_z",
                    "z4_x", "z4_y", "z4_z", "V2")
ERROR_LABELS = ("z1", "z2", "z3_x", "z3_y", "z3_z", "z4_x", "z4_y", "z4_z", "V2")

# (topic, type, frame, what): one row per topic of an exported run (docs/interop.md).
TOPICS = (
    ("/tf_static", "tf2_msgs/msg/TFMessage", "-",
     f"{WORLD_ENU} -> {ODOM_ENU} (identity), {WORLD_ENU} -> {WORLD_NED}, {ODOM_ENU} -> "
     f"{ODOM_NED}, {BODY_FLU} -> {BODY_FRD} (fixed)"),
    ("/tf", "tf2_msgs/msg/TFMessage", "-",
     f"{ODOM_ENU} -> {BODY_FLU}: the vehicle's pose (REP-105)"),
    ("/odom", "nav_msgs/msg/Odometry", f"{ODOM_ENU} / child {BODY_FLU}",
     "REP-105: ENU position, FLU-body-to-ENU attitude; twist in the child frame (FLU): "
     "velocity over ground and angular velocity"),
    ("/imu", "sensor_msgs/msg/Imu", BODY_FLU,
     "REP-145: the FLU body's attitude in ENU and its angular velocity (FLU), the log's true "
     "values; no acceleration (covariance[0] = -1)"),
    ("/ned/odom", "nav_msgs/msg/Odometry", f"{ODOM_NED} / child {BODY_FRD}",
     "the same in the paper's frames: NED position, body-to-NED attitude; twist in FRD "
     "[u, v, w], [p, q, r]"),
    ("/ned/imu", "sensor_msgs/msg/Imu", BODY_FRD,
     "attitude (FRD body to NED) and angular velocity ω (FRD)"),
    ("/dvl/velocity_water", "geometry_msgs/msg/TwistStamped", BODY_FRD,
     "water-relative velocity v_r, as a DVL's water track (true; linear, angular 0)"),
    ("/usbl/fix", "geometry_msgs/msg/PointStamped", BODY_FRD,
     "the USBL fix the law used, e of eq. (24) about the body origin (fresh fixes only)"),
    ("/homing/target_body", "geometry_msgs/msg/PointStamped", BODY_FRD,
     "the target position the law used at each logged instant (fix or prediction)"),
    ("/transponder", "geometry_msgs/msg/PointStamped", WORLD_NED, "the transponder (true)"),
    ("/cmd_wrench", "geometry_msgs/msg/WrenchStamped", BODY_FRD,
     "commanded force [τ_u, 0, 0] N and torques [τ_p, τ_q, τ_r] N m"),
    ("/current/estimate", "geometry_msgs/msg/Vector3Stamped", WORLD_NED,
     "the current the law used (v̂_c, known or zero), NED"),
    ("/current/true", "geometry_msgs/msg/Vector3Stamped", WORLD_NED, "the water's current, NED"),
    ("/homing/errors", "std_msgs/msg/Float64MultiArray", "-",
     "[z1, z2, z3 (3), z4 (3), V2]; layout.dim[0].label names them"),
)


def _require_rosbags():
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ImportError("ROS 2 bags need the rosbags library: pip install "
                          "'usbl-homing[ros]'") from None


def typestore():
    _require_rosbags()
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _stamp_ns(t):
    return int(round(float(t) * 1e9))


class _Messages:
    """Builders of the message types, from one typestore."""

    def __init__(self, ts):
        self.ts = ts
        self.T = ts.types

    def time(self, ns):
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                     nanosec=ns % 1_000_000_000)

    def header(self, ns, frame):
        return self.T["std_msgs/msg/Header"](stamp=self.time(ns), frame_id=frame)

    def vec(self, x):
        return self.T["geometry_msgs/msg/Vector3"](x=float(x[0]), y=float(x[1]), z=float(x[2]))

    def point(self, x):
        return self.T["geometry_msgs/msg/Point"](x=float(x[0]), y=float(x[1]), z=float(x[2]))

    def quat_wxyz(self, q):
        return self.T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]),
                                                      z=float(q[3]), w=float(q[0]))

    def transform(self, ns, parent, child, p, q_wxyz):
        T = self.T
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=self.vec(p),
                                                       rotation=self.quat_wxyz(q_wxyz)))

    def tf(self, transforms):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def point_stamped(self, ns, frame, p):
        return self.T["geometry_msgs/msg/PointStamped"](header=self.header(ns, frame),
                                                        point=self.point(p))

    def vector_stamped(self, ns, frame, v):
        return self.T["geometry_msgs/msg/Vector3Stamped"](header=self.header(ns, frame),
                                                          vector=self.vec(v))

    def odometry(self, ns, frame, child, p, q, v, w):
        T = self.T
        cov = np.zeros(36)
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=self.point(p),
                                             orientation=self.quat_wxyz(q)), covariance=cov)
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=self.vec(v), angular=self.vec(w)),
            covariance=cov.copy())
        return T["nav_msgs/msg/Odometry"](header=self.header(ns, frame), child_frame_id=child,
                                          pose=pose, twist=twist)

    def imu(self, ns, frame, q, w):
        no_accel = np.zeros(9)
        no_accel[0] = -1.0  # REP-145 / sensor_msgs: -1 = not provided
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(ns, frame), orientation=self.quat_wxyz(q),
            orientation_covariance=np.zeros(9), angular_velocity=self.vec(w),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=self.vec((0, 0, 0)),
            linear_acceleration_covariance=no_accel)

    def twist_stamped(self, ns, frame, v):
        T = self.T
        return T["geometry_msgs/msg/TwistStamped"](
            header=self.header(ns, frame),
            twist=T["geometry_msgs/msg/Twist"](linear=self.vec(v), angular=self.vec((0, 0, 0))))

    def wrench(self, ns, frame, tau):
        T = self.T
        return T["geometry_msgs/msg/WrenchStamped"](
            header=self.header(ns, frame),
            wrench=T["geometry_msgs/msg/Wrench"](force=self.vec((tau[0], 0.0, 0.0)),
                                                 torque=self.vec(tau[1:4])))

    def multiarray(self, values, labels):
        T = self.T
        dim = T["std_msgs/msg/MultiArrayDimension"](label=",".join(labels), size=len(labels),
                                                    stride=len(labels))
        return T["std_msgs/msg/Float64MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0),
            data=np.asarray(values, dtype=np.float64))


def _short(text, n=80):
    text = str(text).replace("\n", " ")
    return text if len(text) <= n else text[:n - 3] + "..."


def _read_log(path):
    """A run's log (run.csv or run.npz) as columns, or one line saying why it cannot be:
    cut, garbage, empty, binary, without rows."""
    import warnings

    from ..output import read_run

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy's "empty input file"
            cols = read_run(path)
        lengths = {np.asarray(v).shape for v in cols.values()}
    except Exception as exc:  # noqa: BLE001 - any parse failure of a damaged file: one line
        raise ScenarioError(f"RUN_DIR: {path} is damaged or not a run log "
                            f"({type(exc).__name__}: {_short(exc)})") from None
    if not cols or len(lengths) != 1 or len(next(iter(lengths))) != 1:
        raise ScenarioError(f"RUN_DIR: {path} is damaged or not a run log (its columns "
                            "are not one row of numbers per logged instant)")
    if next(iter(lengths))[0] == 0:
        raise ScenarioError(f"RUN_DIR: {path} holds no logged rows (a header only, or empty)")
    return {k: np.asarray(v, dtype=float) for k, v in cols.items()}


def _runs_of(run_dir):
    """[(prefix, columns dict, transponder or None)] of a run directory (run.csv or run.npz)
    or a campaign's logged runs (DIR/runs/run-K.csv)."""
    import re

    d = Path(run_dir)
    for name in ("run.csv", "run.npz"):
        if (d / name).is_file():
            return [("", _read_log(d / name), d)]
    runs = []
    if (d / "runs").is_dir():
        for p in sorted((d / "runs").iterdir()):
            m = re.fullmatch(r"run-(\d+)\.csv", p.name)
            if m is None:
                if p.name.startswith("."):  # a temporary of a campaign that was killed
                    continue
                raise ScenarioError(f"RUN_DIR: {p} is not a campaign's run log (runs/ holds "
                                    "run-K.csv only); move it away to export the runs")
            runs.append((int(m.group(1)), p))
        runs.sort()
    if (d / "campaign.csv").is_file() and runs:
        return [(f"/run_{k:04d}", _read_log(p), d) for k, p in runs]
    if (d / "campaign.csv").is_file():
        raise ScenarioError(f"RUN_DIR: the campaign in {d} kept no run logs; rerun it with "
                            f"--log-period SECONDS to export its runs")
    raise ScenarioError(f"RUN_DIR: {d} holds neither run.csv or run.npz (a run) nor "
                        f"campaign.csv with runs/ (a campaign)")


def _json_file(path):
    """A summary.json or campaign-settings.json as a dict, or one line."""
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"RUN_DIR: {path} is damaged ({type(exc).__name__}: "
                            f"{_short(exc)})") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"RUN_DIR: {path} is damaged (not a JSON object)")
    return data


def _transponders(run_dir, prefixes, scenario):
    """The transponder of each run: a campaign's drawn target, else the scenario's (the one
    given, else the campaign's own from its settings, else the preset named in
    summary.json)."""
    d = Path(run_dir)
    drawn = {}
    if (d / "campaign.csv").is_file():
        from ..output import read_csv_table

        try:
            table = read_csv_table(d / "campaign.csv")
            for line, row in enumerate(table, start=2):
                if "target_position_ned_m_0" in row:
                    drawn[f"/run_{int(row['run']):04d}"] = np.array(
                        [row[f"target_position_ned_m_{i}"] for i in range(3)], float)
        except Exception as exc:  # noqa: BLE001 - a damaged table: one line
            raise ScenarioError(f"RUN_DIR: {d / 'campaign.csv'} is damaged "
                                f"({type(exc).__name__}: {_short(exc)})") from None
    if all(p in drawn for p in prefixes):
        return [drawn[p] for p in prefixes]
    if scenario is None and (d / "scenario.toml").is_file():  # a run keeps its own
        scenario = str(d / "scenario.toml")
    settings = d / "campaign-settings.json"  # a campaign keeps its parsed scenario
    if scenario is None and settings.is_file():
        source = _json_file(settings).get("scenario")
        if isinstance(source, dict):
            sc = load_scenario(source)
            return [drawn.get(p, np.asarray(sc.target_ned, float)) for p in prefixes]
    if scenario is None:
        meta = d / "summary.json" if (d / "summary.json").is_file() else d / "campaign.json"
        name = None
        if meta.is_file():
            name = _json_file(meta).get("scenario")
            if not isinstance(name, str):
                name = None
        try:
            sc = load_scenario(name) if name else None
        except ScenarioError:
            sc = None
        if sc is None:
            raise ScenarioError(f"--scenario: the run in {d} does not record its transponder "
                                f"(scenario {name!r} is not a preset); give the run's "
                                f"scenario file")
    else:
        sc = load_scenario(scenario)
    return [drawn.get(p, np.asarray(sc.target_ned, float)) for p in prefixes]


def _latched_qos():
    """/tf_static's QoS as tf2 publishes it (reliable, transient local, keep last 1), so that
    ``ros2 bag play`` latches it for late subscribers."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    never = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL, deadline=never, lifespan=never,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
               avoid_ros_namespace_conventions=False)


def _check_transponder(run, cols, target, scenario):
    """The log's true range (column ``true_range``) must be |target - p| at every row: a
    scenario that is not the run's is refused, not exported with a wrong transponder."""
    if "true_range" not in cols:
        return
    p = np.column_stack([cols["x"], cols["y"], cols["z"]])
    rng = np.linalg.norm(target - p, axis=1)
    err = np.max(np.abs(rng - cols["true_range"]) / np.maximum(cols["true_range"], 1.0))
    if err > 1e-9:
        src = f"the scenario {scenario!r}" if scenario is not None else "the preset it names"
        raise ScenarioError(f"--scenario: the transponder {np.round(target, 3).tolist()} of "
                            f"{src} does not match the log of run {run} (its true range "
                            f"differs by up to {err:.2g} relative); give the run's scenario")


def export_rosbag2(run_dir, out, scenario=None):
    """Write the run (or the campaign's logged runs, one topic namespace /run_KKKK each) in
    ``run_dir`` as a rosbag2 directory ``out`` with MCAP storage. Returns the number of
    messages written. The topics are ``TOPICS``."""
    _require_rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer

    from ..outdir import check_place, sweep

    out = check_place(out, must_be_new=True, what="a bag")
    runs = _runs_of(run_dir)
    need = sum(8 * len(c) * len(next(iter(c.values()))) for _, c, _ in runs) * 3
    check_place(out, must_be_new=True, need_bytes=need, what="a bag")
    targets = _transponders(run_dir, [p for p, _, _ in runs], scenario)
    for (prefix, cols, _), target in zip(runs, targets):
        _check_transponder(prefix or str(run_dir), cols, target, scenario)
    for prefix, cols, _ in runs:
        missing = [c for c in REQUIRED_COLUMNS if c not in cols]
        if missing:
            raise ScenarioError(f"RUN_DIR: the log of run {prefix or run_dir} lacks the "
                                f"columns {', '.join(missing)}")
    ts = typestore()
    mk = _Messages(ts)
    count = 0
    out.parent.mkdir(parents=True, exist_ok=True)
    sweep(out)
    # written at a temporary sibling (rosbags makes it: it must not exist), renamed into
    # place when complete; removed on any failure
    import os
    import tempfile

    holder = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    partial = holder / out.name
    try:
        with Writer(partial, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = {}

            def put(topic, msg, ns):
                nonlocal count
                if topic not in conns:
                    qos = (_latched_qos(),) if topic.endswith("/tf_static") else ()
                    conns[topic] = writer.add_connection(topic, msg.__msgtype__,
                                                         typestore=ts,
                                                         offered_qos_profiles=qos)
                writer.write(conns[topic], ns, ts.serialize_cdr(msg, msg.__msgtype__))
                count += 1

            for (prefix, cols, _), target in zip(runs, targets):
                _write_run(put, mk, prefix, cols, target)
        mcap = next(partial.glob("*.mcap"))  # the storage file is named after the directory
        if mcap.name != f"{out.name}.mcap":
            mcap.rename(partial / f"{out.name}.mcap")
            meta = partial / "metadata.yaml"
            meta.write_text(meta.read_text().replace(mcap.name, f"{out.name}.mcap"))
        if out.exists():
            raise ScenarioError(f"--out: {out} appeared while the bag was written; it is "
                                "left alone")
        os.replace(partial, out)
    finally:
        shutil.rmtree(holder, ignore_errors=True)
    return count


def _write_run(put, mk, prefix, c, target):
    ns_run = prefix.strip("/")
    body = f"{ns_run}/{BODY_FRD}" if ns_run else BODY_FRD
    body_flu = f"{ns_run}/{BODY_FLU}" if ns_run else BODY_FLU
    t = c["t"]
    n = len(t)
    P = np.column_stack([c["x"], c["y"], c["z"]])
    Q = np.column_stack([c["qw"], c["qx"], c["qy"], c["qz"]])
    has_e = all(k in c for k in ("e_x", "e_y", "e_z"))
    if has_e:
        E = np.column_stack([c["e_x"], c["e_y"], c["e_z"]])
    else:  # older logs: the true body-frame position of the transponder
        E = np.array([quat_to_rotmat(Q[k]).T @ (target - P[k]) for k in range(n)])
    fresh = c["fix_fresh"] > 0.5 if "fix_fresh" in c else np.ones(n, bool)
    ns0 = _stamp_ns(t[0])
    odom = f"{ns_run}/{ODOM_ENU}" if ns_run else ODOM_ENU
    odom_ned = f"{ns_run}/{ODOM_NED}" if ns_run else ODOM_NED
    put("/tf_static", mk.tf([
        mk.transform(ns0, WORLD_ENU, odom, (0, 0, 0), _IDENTITY_WXYZ),
        mk.transform(ns0, WORLD_ENU, WORLD_NED, (0, 0, 0), _Q_ENU_NED_WXYZ),
        mk.transform(ns0, odom, odom_ned, (0, 0, 0), _Q_ENU_NED_WXYZ),
        mk.transform(ns0, body_flu, body, (0, 0, 0), _Q_FLU_FRD_WXYZ)]), ns0)
    for k in range(n):
        ns = _stamp_ns(t[k])
        q = Q[k]
        q_enu = enu_flu_from_ned_frd(q)
        p_enu = enu_from_ned(P[k])
        v_frd, w_frd = (c["u"][k], c["v"][k], c["w"][k]), (c["p"][k], c["q"][k], c["r"][k])
        put(prefix + "/tf", mk.tf([mk.transform(ns, odom, body_flu, p_enu, q_enu)]), ns)
        put(prefix + "/odom", mk.odometry(ns, odom, body_flu, p_enu, q_enu, flu_from_frd(v_frd),
                                          flu_from_frd(w_frd)), ns)
        put(prefix + "/imu", mk.imu(ns, body_flu, q_enu, flu_from_frd(w_frd)), ns)
        put(prefix + "/ned/odom", mk.odometry(ns, odom_ned, body, P[k], q, v_frd, w_frd), ns)
        put(prefix + "/ned/imu", mk.imu(ns, body, q, w_frd), ns)
        put(prefix + "/dvl/velocity_water",
            mk.twist_stamped(ns, body, (c["ur"][k], c["vr"][k], c["wr"][k])), ns)
        if fresh[k]:
            put(prefix + "/usbl/fix", mk.point_stamped(ns, body, E[k]), ns)
        put(prefix + "/homing/target_body", mk.point_stamped(ns, body, E[k]), ns)
        put(prefix + "/transponder", mk.point_stamped(ns, WORLD_NED, target), ns)
        put(prefix + "/cmd_wrench", mk.wrench(ns, body, [c[f"tau_{a}"][k] for a in "upqr"]),
            ns)
        put(prefix + "/current/estimate", mk.vector_stamped(
            ns, WORLD_NED, (c["vc_hat_n"][k], c["vc_hat_e"][k], c["vc_hat_d"][k])), ns)
        put(prefix + "/current/true", mk.vector_stamped(
            ns, WORLD_NED, (c["vc_n"][k], c["vc_e"][k], c["vc_d"][k])), ns)
        put(prefix + "/homing/errors",
            mk.multiarray([c[name][k] for name in ERROR_LABELS], ERROR_LABELS), ns)


def read_messages(bag, topics=None):
    """{topic: (msgtype, [(bag time ns, message), ...])} of a rosbag2 directory (any
    storage the rosbags library reads)."""
    _require_rosbags()
    from rosbags.rosbag2 import Reader

    ts = typestore()
    out = {}
    meta = Path(bag) / "metadata.yaml"
    if meta.is_file():  # the Reader decodes it without a word on a binary file
        _read_text(meta, f"BAG: {meta}")
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for c in conns:
            out.setdefault(c.topic, (c.msgtype, []))
        for conn, ns, raw in reader.messages(connections=conns):
            out[conn.topic][1].append((ns, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def stamp_seconds(msg):
    """A message's header stamp in seconds."""
    s = msg.header.stamp
    return s.sec + s.nanosec * 1e-9


def stamp_ns(msg):
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)
