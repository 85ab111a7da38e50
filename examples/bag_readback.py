"""Read an exported bag back, as a ROS tool would, and draw it: the stand-in for a Foxglove
screenshot (Foxglove cannot run on the build machine). Only the bag is read, with the
``mcap`` / ``mcap-ros2-support`` reader (not the library that wrote it); positions are put
into ROS's ENU ``map`` frame with the bag's own ``/tf_static`` transform.

    PYTHONPATH=src python examples/bag_readback.py BAG --out docs/img/bag-readback.png
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402


def read_bag(bag):
    """{topic: [(t_s, message)]} from the .mcap file of a rosbag2 directory."""
    path = next(Path(bag).glob("*.mcap"))
    out = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time * 1e-9, msg))
    return out


def figure(bag):
    m = read_bag(bag)
    static = {(t.header.frame_id, t.child_frame_id): t.transform.rotation
              for t in m["/tf_static"][0][1].transforms}
    r = static[("map", "map_ned")]
    ned_to_enu = Rotation.from_quat([r.x, r.y, r.z, r.w])
    r = static[("map", "odom")]
    map_from_odom = Rotation.from_quat([r.x, r.y, r.z, r.w])  # the identity, for a simulator
    p = np.array([[o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z]
                  for _, o in m["/odom"]])  # REP-105: ENU, in odom
    t = np.array([s for s, _ in m["/odom"]])
    p_enu = map_from_odom.apply(p)
    tp = m["/transponder"][0][1].point
    tp_enu = ned_to_enu.apply([tp.x, tp.y, tp.z])
    wrench = np.array([[w.wrench.force.x, w.wrench.torque.x, w.wrench.torque.y,
                        w.wrench.torque.z] for _, w in m["/cmd_wrench"]])
    err = m["/homing/errors"]
    labels = err[0][1].layout.dim[0].label.split(",")
    V2 = np.array([e.data[labels.index("V2")] for _, e in err])
    fix = np.array([[f.point.x, f.point.y, f.point.z] for _, f in m["/usbl/fix"]])
    t_fix = np.array([s for s, _ in m["/usbl/fix"]])

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    a = ax[0, 0]
    a.plot(p_enu[:, 0], p_enu[:, 1], label="/odom (in map, ENU)")
    a.plot(*p_enu[0, :2], "go", label="start")
    a.plot(tp_enu[0], tp_enu[1], "r*", ms=12, label="/transponder")
    a.set(xlabel="east (m)", ylabel="north (m)", title="top view, ENU map frame")
    a.set_aspect("equal")
    a.legend(fontsize=8)
    a = ax[0, 1]
    a.plot(t, p_enu[:, 2], label="up (ENU z)")
    a.plot(t_fix, np.linalg.norm(fix, axis=1), label="|/usbl/fix| range")
    a.set(xlabel="t (s)", ylabel="m", title="height and USBL range")
    a.legend(fontsize=8)
    a = ax[1, 0]
    for k, name in enumerate(["force.x τ_u (N)", "torque.x τ_p (N m)", "torque.y τ_q (N m)",
                              "torque.z τ_r (N m)"]):
        a.plot(t, wrench[:, k], label=name, lw=0.8)
    a.set(xlabel="t (s)", title="/cmd_wrench (base_link_frd)", xlim=(0, 60))
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.semilogy(t, V2)
    a.set(xlabel="t (s)", ylabel="V2", title="/homing/errors: V2 (label from the layout)")
    fig.suptitle(f"{Path(bag).name}: read back from the bag ({sum(len(v) for v in m.values())} "
                 f"messages, {len(m)} topics)")
    fig.tight_layout()
    return fig


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bag")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    figure(args.bag).savefig(args.out, dpi=100)


if __name__ == "__main__":
    main()
