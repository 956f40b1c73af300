"""The ROS monitor node under load: latency from message stamp to verdict, CPU and memory.

    nice -n 10 .venv/bin/python benchmarks/ros_monitor.py [--rates 200 1000] [--duration 600]

Needs ROS 1 (Debian's packages, see the `ros` extra) and the Baxter bags (REVERTIVE_SHARED or
../shared). A private `rosmaster` starts on a free loopback port; a library (HMMs, F2) is trained
on the three bags; for each rate, `revertive ros monitor` runs as its own process while this process
publishes S06's `/tag_multimodal` messages in a loop at the rate, each stamped with the wall
clock just before it is sent, and subscribes to `/revertive/verdict`. Latency is the verdict's
arrival here minus its sample's stamp (two hops: input to node, verdict back). The node's CPU
(user + system, % of one core) and resident memory come from /proc at the end of the first 10 s
(start) and at the end (end). The baseline is `MonitorCore` alone in this process on the same
messages (no ROS): its per-message time, and the ROS path's median latency over it.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from revertive.ros.rospy_env import import_rospy

REPO = Path(__file__).resolve().parents[1]


def _shared() -> Path:
    env = os.environ.get("REVERTIVE_SHARED")
    return Path(env) if env else (REPO / ".." / "shared").resolve()


def _proc_stats(pid: int) -> tuple[float, float]:
    """(CPU seconds user + system, resident MB) of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
               if line.startswith("VmRSS:")) / 1024
    return cpu, rss


def _train(folder: Path, bags: Path) -> Path:
    from revertive.introspection import SkillLibrary
    from revertive.io.rosbag import read_bag

    out = folder / "library"
    recs = [read_bag(bags / f"{s}.bag", "baxter_tag_multimodal")[0] for s in ("S04", "S05", "S06")]
    SkillLibrary(model="hmm", detector="f2", random_state=0,
                 model_params={"n_states": 3, "n_iter": 10}).fit(recs).save(out)
    return out


def _baseline(library_dir: Path, msgs: list) -> float:
    """Median seconds per message of `MonitorCore` alone (genpy messages, no transport)."""
    from revertive.introspection import SkillLibrary
    from revertive.io.mapping import load_mapping
    from revertive.ros.monitor import MonitorCore

    core = MonitorCore(SkillLibrary.load(library_dir), load_mapping("baxter_tag_multimodal"))
    times = []
    for i, m in enumerate(msgs):
        t0 = time.perf_counter()
        core.on_message("/tag_multimodal", m, i, "birl_baxter_tasks/Tag_MultiModal")
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _run_rate(rospy, library_dir: Path, msgs: list, rate: float, duration: float, log: Path
              ) -> dict:
    import genpy
    from std_msgs.msg import String

    ns = f"/bench{int(rate)}"
    cmd = [str(Path(sys.executable).parent / "revertive"), "ros", "monitor", str(library_dir),
           "--mapping", "baxter_tag_multimodal", "--namespace", ns, "--expected-hz", str(rate),
           f"__name:=revertive_monitor_bench{int(rate)}"]
    node = subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
    latencies: list[int] = []
    lock = threading.Lock()

    def on_verdict(msg) -> None:
        now = time.time_ns()
        stamp = int(msg.data.split('"stamp_ns": ', 1)[1].split(",", 1)[0])
        with lock:
            latencies.append(now - stamp)

    sub = rospy.Subscriber(f"{ns}/verdict", String, on_verdict, queue_size=100000,
                           tcp_nodelay=True)
    pub = rospy.Publisher("/tag_multimodal", type(msgs[0]), queue_size=100000, tcp_nodelay=True)
    deadline = time.monotonic() + 180
    while pub.get_num_connections() == 0 or sub.get_num_connections() == 0:
        if time.monotonic() > deadline or node.poll() is not None:
            raise RuntimeError(f"the monitor did not connect (see {log})")
        time.sleep(0.1)
    time.sleep(1.0)
    period = 1.0 / rate
    start = time.monotonic()
    n_sent, next_t, start_stats = 0, start, None
    while True:
        now = time.monotonic()
        if now - start >= duration:
            break
        if start_stats is None and now - start >= min(10.0, duration / 2):
            start_stats = _proc_stats(node.pid) + (now,)
        m = msgs[n_sent % len(msgs)]
        ns_now = time.time_ns()
        m.header.stamp = genpy.Time(ns_now // 1_000_000_000, ns_now % 1_000_000_000)
        pub.publish(m)
        n_sent += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    end_t = time.monotonic()
    end_stats = _proc_stats(node.pid)
    time.sleep(2.0)
    node.terminate()
    node.wait(20)
    sub.unregister()
    pub.unregister()
    lat = np.asarray(latencies, dtype=float) * 1e-6
    cpu = 100 * (end_stats[0] - start_stats[0]) / (end_t - start_stats[2])
    return {"rate": rate, "sent": n_sent, "verdicts": lat.size, "p50": np.percentile(lat, 50),
            "p99": np.percentile(lat, 99), "max": lat.max(), "cpu": cpu,
            "rss_start": start_stats[1], "rss_end": end_stats[1],
            "achieved_hz": n_sent / (end_t - start)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[200.0, 1000.0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds per rate")
    args = parser.parse_args()
    rospy = import_rospy()
    import rosbag
    import rosgraph

    bags = _shared() / "data" / "baxter_pick_and_place"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        os.environ.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
                          ROS_HOME=str(tmp / "ros"))
        master = subprocess.Popen(["rosmaster", "--core", "-p", str(port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            while not rosgraph.is_master_online():
                time.sleep(0.1)
            library = _train(tmp, bags)
            with rosbag.Bag(str(bags / "S06.bag")) as b:
                msgs = [m for _, m, _ in b.read_messages(topics=["/tag_multimodal"])]
            base = _baseline(library, msgs)
            rospy.init_node("revertive_bench", disable_signals=True)
            print(f"baseline: MonitorCore alone {base * 1e6:.0f} us per message (median)")
            print(f"{'rate Hz':>8s} {'sent':>8s} {'verdicts':>9s} {'p50 ms':>7s} {'p99 ms':>7s} "
                  f"{'max ms':>7s} {'p50/base':>8s} {'CPU %':>6s} {'RSS start MB':>12s} "
                  f"{'RSS end MB':>10s}")
            for rate in args.rates:
                r = _run_rate(rospy, library, msgs, rate, args.duration,
                              tmp / f"monitor{int(rate)}.log")
                print(f"{r['rate']:8.0f} {r['sent']:8d} {r['verdicts']:9d} {r['p50']:7.2f} "
                      f"{r['p99']:7.2f} {r['max']:7.1f} {r['p50'] * 1e-3 / base:8.1f} "
                      f"{r['cpu']:6.1f} {r['rss_start']:12.1f} {r['rss_end']:10.1f}"
                      f"   (sent at {r['achieved_hz']:.0f} Hz)", flush=True)
        finally:
            master.terminate()
            master.wait(10)


if __name__ == "__main__":
    main()
