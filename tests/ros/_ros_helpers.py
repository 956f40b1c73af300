"""Helpers of the live-core tests: the monitor as a subprocess, topic collectors, bag writing."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


def revertive_command() -> list[str]:
    script = Path(sys.executable).parent / "revertive"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "from revertive.cli import app; app()"]


def start_monitor(library: Path, mapping: str, namespace: str, *options: str,
                  name: str = "revertive_monitor", log: Path | None = None
                  ) -> subprocess.Popen:
    """`revertive ros monitor` as a child process, remapped to node `name`."""
    cmd = [*revertive_command(), "ros", "monitor", str(library), "--mapping", mapping,
           "--namespace", namespace, *options, f"__name:={name}"]
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))


def launch_monitor(library: Path, namespace: str, log: Path, **params: str) -> subprocess.Popen:
    """`roslaunch revertive_ros monitor.launch` (node /revertive_monitor, options as params)."""
    from revertive.ros import launch_path

    env = dict(os.environ, ROS_PACKAGE_PATH=str(launch_path()),
               REVERTIVE=revertive_command()[0])
    args = [f"library:={library}", f"namespace:={namespace}",
            *(f"{k}:={v}" for k, v in params.items())]
    return subprocess.Popen(["roslaunch", "revertive_ros", "monitor.launch", *args], env=env,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115


def wait_for(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the monitor exited with code {proc.returncode}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def subscribed(topic: str, node: str) -> bool:
    """Whether `node` subscribes to `topic` (asked of the master)."""
    import rosgraph

    _, subs, _ = rosgraph.Master("/revertive_tests").getSystemState()
    return any(t == topic and node in nodes for t, nodes in subs)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class Collector:
    """Everything published on one topic, in arrival order (thread-safe)."""

    def __init__(self, rospy, topic: str, cls) -> None:
        self.items: list = []
        self._lock = threading.Lock()
        self.sub = rospy.Subscriber(topic, cls, self._add, queue_size=100000)

    def _add(self, msg) -> None:
        with self._lock:
            self.items.append(msg)

    def snapshot(self) -> list:
        with self._lock:
            return list(self.items)

    def json(self) -> list[dict]:
        return [json.loads(m.data) for m in self.snapshot()]

    def close(self) -> None:
        self.sub.unregister()


def offline_verdicts(library, bag: Path) -> tuple[list[tuple[int, object]], list[tuple]]:
    """Sample-for-sample offline verdicts of the imported bag, as `revertive evaluate` runs them:
    [(stamp_ns, Verdict)] over the monitored segments, and the segments (skill, a, b)."""
    from revertive.io.rosbag import read_bag

    rec, _ = read_bag(bag, "baxter_tag_multimodal")
    t0 = int(rec.metadata["t0_unix_ns"])
    stamps = t0 + np.round(rec.t * 1e9).astype(np.int64)
    monitor = library.monitor()
    out = []
    for skill, a, b in rec.segments():
        for i, v in zip(range(a, b), monitor.run(skill, rec.X[a:b]), strict=True):
            out.append((int(stamps[i]), v))
    return out, rec.segments()


def write_pulse_bag(src: Path, dst: Path, start_ns: int, stop_ns: int, onset_ns: int,
                    duration_ns: int, force: tuple[float, float, float], skip: range = range(0)
                    ) -> int:
    """Copy the messages of `src` stamped in [start_ns, stop_ns] to `dst` (rosbags writer), adding
    `force` (N) to wrench_stamped.wrench.force from `onset_ns` for `duration_ns`, and leaving out
    the copied messages numbered in `skip`. Returns the number of messages changed."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    n_changed = n_copied = 0
    with AnyReader([src], default_typestore=store) as reader, Writer(dst) as writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                                md5sum=c.digest)
        for conn, bag_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if not start_ns <= stamp <= stop_ns:
                continue
            n_copied += 1
            if n_copied - 1 in skip:
                continue
            if onset_ns <= stamp < onset_ns + duration_ns:
                f = msg.wrench_stamped.wrench.force
                f = dataclasses.replace(f, x=f.x + force[0], y=f.y + force[1], z=f.z + force[2])
                w = dataclasses.replace(msg.wrench_stamped.wrench, force=f)
                ws = dataclasses.replace(msg.wrench_stamped, wrench=w)
                msg = dataclasses.replace(msg, wrench_stamped=ws)
                n_changed += 1
            # the reader's typestore holds the types registered from the bag's definitions
            writer.write(conns[conn.id], bag_ns, reader.typestore.serialize_ros1(msg, conn.msgtype))
    return n_changed


def play(bag: Path, *args: str) -> subprocess.Popen:
    """`rosbag play` in its own process group (the script runs the player as a child), with an
    outgoing queue long enough that a slow subscriber on a loaded machine loses nothing."""
    return subprocess.Popen(["rosbag", "play", "--wait-for-subscribers", "-q", "--queue", "100000",
                             *args, str(bag)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            start_new_session=True)


def kill_player(proc: subprocess.Popen) -> None:
    """Kill `rosbag play` and its player child at once (SIGKILL to its process group)."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
