"""Small synthetic bags (ROS 1 with a custom type, ROS 2 with standard types) for the tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

SAMPLE_TYPE = "test_msgs/msg/TaggedSample"
SAMPLE_DEF = """std_msgs/Header header
geometry_msgs/PoseStamped endpoint
geometry_msgs/WrenchStamped wrench_stamped
int32 tag
"""
T0_NS = 1_600_000_000_000_000_000

#: A mapping of the synthetic ROS 1 bags, same layout as the shipped Baxter one.
SAMPLE_MAPPING = f"""
name = "test_tagged"
robot = "testbot"
[[topics]]
topic = "/tagged"
msgtype = "{SAMPLE_TYPE}"
[topics.channels]
x = "endpoint.pose.position.x"
y = "endpoint.pose.position.y"
z = "endpoint.pose.position.z"
qx = "endpoint.pose.orientation.x"
qy = "endpoint.pose.orientation.y"
qz = "endpoint.pose.orientation.z"
qw = "endpoint.pose.orientation.w"
fx = "wrench_stamped.wrench.force.x"
fy = "wrench_stamped.wrench.force.y"
fz = "wrench_stamped.wrench.force.z"
tx = "wrench_stamped.wrench.torque.x"
ty = "wrench_stamped.wrench.torque.y"
tz = "wrench_stamped.wrench.torque.z"
[topics.skill]
field = "tag"
[topics.skill.labels]
0 = ""
1 = "reach"
2 = "grasp"
"""


def ros1_store():
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(SAMPLE_DEF, SAMPLE_TYPE))
    return store


def _stamp(store, ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def make_sample_msg(store, ns: int, x: np.ndarray, tag: int, seq: int = 0):
    """One TaggedSample message with stamp `ns`, 13-D values `x` and skill tag."""
    T = store.types
    header = T["std_msgs/msg/Header"](seq=seq, stamp=_stamp(store, ns), frame_id="base")
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x[0], y=x[1], z=x[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](x=x[3], y=x[4], z=x[5], w=x[6]),
    )
    wrench = T["geometry_msgs/msg/Wrench"](
        force=T["geometry_msgs/msg/Vector3"](x=x[7], y=x[8], z=x[9]),
        torque=T["geometry_msgs/msg/Vector3"](x=x[10], y=x[11], z=x[12]),
    )
    return T[SAMPLE_TYPE](
        header=header,
        endpoint=T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
        wrench_stamped=T["geometry_msgs/msg/WrenchStamped"](header=header, wrench=wrench),
        tag=int(tag),
    )


def synthetic_samples(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (ns, 10 ms apart), values (n, 13) and tags 0,1..,2..,0 of a fake trial."""
    rng = np.random.default_rng(seed)
    stamps = T0_NS + np.arange(n, dtype=np.int64) * 10_000_000
    X = rng.normal(size=(n, 13))
    tags = np.zeros(n, dtype=int)
    tags[n // 5 : n // 2] = 1
    tags[n // 2 : 4 * n // 5] = 2
    return stamps, X, tags


def write_ros1_bag(
    path: Path, stamps, X, tags, *, topic: str = "/tagged", chunk_threshold: int | None = None
) -> Path:
    from rosbags.rosbag1 import Writer

    store = ros1_store()
    writer = Writer(path)
    if chunk_threshold is not None:
        writer.chunk_threshold = chunk_threshold
    with writer:
        conn = writer.add_connection(topic, SAMPLE_TYPE, typestore=store)
        for i, (ns, x, tag) in enumerate(zip(stamps, X, tags, strict=True)):
            msg = make_sample_msg(store, int(ns), x, int(tag), seq=i)
            # receive time: always increasing, whatever the header stamps say
            writer.write(
                conn, T0_NS + i * 10_000_000 + 1000, store.serialize_ros1(msg, SAMPLE_TYPE)
            )
    return path


#: Mapping of the two-topic ROS 2 bags: pose at 100 Hz (the clock), wrench at 60 Hz.
TWO_TOPIC_MAPPING = """
name = "two_topics"
clock = "/pose"
[[topics]]
topic = "/pose"
msgtype = "geometry_msgs/msg/PoseStamped"
[topics.channels]
x = "pose.position.x"
y = "pose.position.y"
z = "pose.position.z"
qx = "pose.orientation.x"
qy = "pose.orientation.y"
qz = "pose.orientation.z"
qw = "pose.orientation.w"
[[topics]]
topic = "/wrench"
msgtype = "geometry_msgs/msg/WrenchStamped"
[topics.channels]
fx = "wrench.force.x"
fy = "wrench.force.y"
fz = "wrench.force.z"
tx = "wrench.torque.x"
ty = "wrench.torque.y"
tz = "wrench.torque.z"
"""


def write_ros2_two_topics(path: Path, pose_ns, pose, wrench_ns, wrench) -> Path:
    from rosbags.rosbag2 import Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    with Writer(path, version=8) as writer:
        cp = writer.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        cw = writer.add_connection("/wrench", "geometry_msgs/msg/WrenchStamped", typestore=store)
        msgs = []
        for ns, p in zip(pose_ns, pose, strict=True):
            m = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](stamp=_stamp(store, int(ns)), frame_id="base"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6]),
                ),
            )
            msgs.append((int(ns), cp, store.serialize_cdr(m, cp.msgtype)))
        for ns, w in zip(wrench_ns, wrench, strict=True):
            m = T["geometry_msgs/msg/WrenchStamped"](
                header=T["std_msgs/msg/Header"](stamp=_stamp(store, int(ns)), frame_id="ft"),
                wrench=T["geometry_msgs/msg/Wrench"](
                    force=T["geometry_msgs/msg/Vector3"](x=w[0], y=w[1], z=w[2]),
                    torque=T["geometry_msgs/msg/Vector3"](x=w[3], y=w[4], z=w[5]),
                ),
            )
            msgs.append((int(ns), cw, store.serialize_cdr(m, cw.msgtype)))
        for ns, conn, data in sorted(msgs, key=lambda m: m[0]):
            writer.write(conn, ns, data)
    return path
