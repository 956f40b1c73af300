"""The rospy (ROS 1) front end of the monitor node: subscriptions, decoding, publishing.

Each mapped topic is subscribed as `rospy.AnyMsg`, so any message type works without its Python
package installed: the class is generated once per publisher's type from the message definition
the connection header carries (as `rosbag` does). Decoded messages go to `MonitorCore`; its
outputs are published under the namespace (default /revertive): `verdict` (String, JSON),
`anomaly` (Bool, latched, on change), `metric`, `threshold`, `log_likelihood` (Float64), `alarm`
(String, JSON per onset and offset) and `/diagnostics` (DiagnosticArray) at `diagnostics_hz`.
Each counted cause of dropped or bad messages is logged once (rospy.logwarn), then only counted;
messages lost before they reach the node (queue overflow, lossy link) are counted from gaps in
each publisher's `header.seq` (rosbag play and rospy publishers number messages contiguously).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, fields
from typing import Any

from revertive.exceptions import ValidationError
from revertive.ros.monitor import (
    DiagnosticLevel,
    MonitorCore,
    MonitorOutput,
    StreamHealth,
    benign,
)
from revertive.ros.rospy_env import import_rospy

__all__ = ["MonitorOptions", "RospyMonitorNode"]


@dataclass
class MonitorOptions:
    """Every option of `revertive ros monitor`; each is also the private parameter `~name`."""

    library: str = ""
    mapping: str = ""
    namespace: str = "/revertive"
    debounce: int = -1  # -1 for the monitor settings: the library's (`SkillLibrary.monitor`)
    warmup: int = -1
    max_dropouts: int = -1
    expected_hz: float = 0.0  # 0: estimated from the first stamps
    stall_after: float = 0.0  # 0: five expected sample periods
    error_after: float = 1.0
    diagnostics_hz: float = 5.0
    queue_size: int = 10000
    stale: str = ""  # "" for the policy fields: the mapping's [policy] (or the import default)
    nan: str = ""
    duplicate_stamps: str = ""
    non_monotonic: str = ""
    unknown_label: str = ""

    @classmethod
    def resolve(cls, given: dict[str, Any], get_param: Any) -> MonitorOptions:
        """Command line (`given`, explicitly set values) over private parameters over defaults."""
        out = {}
        for f in fields(cls):
            default = f.default
            value = given[f.name] if given.get(f.name) is not None else get_param(
                f"~{f.name}", default)
            out[f.name] = type(default)(value)
        return cls(**out)

    def monitor_settings(self) -> dict[str, int | None]:
        """debounce, warmup and max_dropouts for `SkillLibrary.monitor`: None (the library's)
        where not set (-1)."""
        out = {}
        for name in ("debounce", "warmup", "max_dropouts"):
            v = getattr(self, name)
            if v < -1:
                raise ValidationError(f"{name} (--{name.replace('_', '-')} or ~{name}) must be "
                                      f">= 0 (-1: the library's), got {v}")
            out[name] = None if v == -1 else v
        return out

    def policy_changes(self) -> dict[str, str]:
        names = ("stale", "nan", "duplicate_stamps", "non_monotonic", "unknown_label")
        return {n: getattr(self, n) for n in names if getattr(self, n)}


class _Decoder:
    """AnyMsg -> message object, with one generated class per (type, md5sum)."""

    def __init__(self) -> None:
        import genpy.dynamic

        self._generate = genpy.dynamic.generate_dynamic
        self._classes: dict[tuple[str, str], Any] = {}

    def decode(self, any_msg: Any) -> tuple[Any, str]:
        header = any_msg._connection_header
        msgtype, md5 = header["type"], header.get("md5sum", "")
        cls = self._classes.get((msgtype, md5))
        if cls is None:
            cls = self._generate(msgtype, header["message_definition"])[msgtype]
            self._classes[msgtype, md5] = cls
        return cls().deserialize(any_msg._buff), msgtype


class RospyMonitorNode:
    """Runs a `MonitorCore` on a live ROS 1 graph (call after `rospy.init_node`)."""

    def __init__(self, core: MonitorCore, options: MonitorOptions) -> None:
        self.rospy = rospy = import_rospy()
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Bool, Float64, String

        self.core, self.options = core, options
        self._lock = threading.Lock()
        self._decoder = _Decoder()
        self._logged: set[tuple[str, str]] = set()
        self._seq: dict[tuple[str, str], int] = {}
        ns = options.namespace.rstrip("/")

        def pub(name: str, cls: Any, latch: bool = False) -> Any:
            return rospy.Publisher(f"{ns}/{name}", cls, queue_size=1000, latch=latch,
                                   tcp_nodelay=True)

        self._verdict, self._alarm = pub("verdict", String), pub("alarm", String)
        self._anomaly = pub("anomaly", Bool, latch=True)
        self._metric, self._threshold = pub("metric", Float64), pub("threshold", Float64)
        self._log_lik = pub("log_likelihood", Float64)
        self._diag = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=10)
        self._msg = {"String": String, "Bool": Bool, "Float64": Float64}
        self._anomaly.publish(Bool(False))
        core.start(time.time_ns())
        self._subs = [
            rospy.Subscriber(topic, rospy.AnyMsg, self._on_message, callback_args=topic,
                             queue_size=options.queue_size, tcp_nodelay=True)
            for topic in core.topics
        ]
        self._timer = rospy.Timer(rospy.Duration(1.0 / options.diagnostics_hz), self._on_timer)

    def _on_message(self, any_msg: Any, topic: str) -> None:
        now = time.time_ns()
        try:
            msg, msgtype = self._decoder.decode(any_msg)
        except Exception as exc:  # a message that does not decode is counted, never fatal
            with self._lock:
                self.core.assembler.count(topic, "undecodable message",
                                          f"{type(exc).__name__}: {exc}")
            return
        with self._lock:
            self._check_seq(topic, any_msg, msg)
            out = self.core.on_message(topic, msg, now, msgtype)
        if out is not None:
            self._publish(out)

    def _check_seq(self, topic: str, any_msg: Any, msg: Any) -> None:
        """Count messages lost on the way (a rospy queue overflow, a lossy link): gaps in each
        publisher's header.seq. A seq that goes back is a restarted publisher, not a loss."""
        seq = getattr(getattr(msg, "header", None), "seq", None)
        if not isinstance(seq, int):
            return
        key = (topic, any_msg._connection_header.get("callerid", ""))
        last = self._seq.get(key)
        self._seq[key] = seq
        if last is not None and seq > last + 1:
            self.core.assembler.count(topic, "lost before the node (gaps in header.seq)",
                                      f"seq {last} -> {seq}", n=seq - last - 1)

    def _publish(self, out: MonitorOutput) -> None:
        String, Float64 = self._msg["String"], self._msg["Float64"]
        v = out.verdict
        self._verdict.publish(String(out.verdict_json()))
        self._metric.publish(Float64(v.metric))
        self._threshold.publish(Float64(v.threshold))
        self._log_lik.publish(Float64(v.log_lik))
        if out.anomaly_changed is not None:
            self._anomaly.publish(self._msg["Bool"](out.anomaly_changed))
        for event in out.alarms:
            self._alarm.publish(String(json.dumps(event.to_dict())))

    def _on_timer(self, _event: Any = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        with self._lock:
            level, why, values = self.core.diagnostics(time.time_ns())
            new = [k for k in self.core.assembler.first_detail if k not in self._logged]
            details = {k: self.core.assembler.first_detail[k] for k in new}
        for (topic, cause), detail in details.items():
            self._logged.add((topic, cause))
            log = self.rospy.loginfo if benign(cause) else self.rospy.logwarn
            log("revertive monitor: %s: %s (first: %s); further ones are only "
                               "counted in /diagnostics", topic, cause, detail)
        status = DiagnosticStatus(level=level, name=f"revertive monitor {self.options.namespace}",
                                  message=f"{DiagnosticLevel.NAMES[level]}: {why}",
                                  hardware_id=self.rospy.get_name())
        status.values = [KeyValue(k, v) for k, v in values.items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.rospy.Time.now()
        self._diag.publish(arr)

    def spin(self) -> None:
        self.rospy.spin()
        with self._lock:
            events = self.core.close()
        for event in events:
            self._alarm.publish(self._msg["String"](json.dumps(event.to_dict())))


def health_from(options: MonitorOptions) -> StreamHealth:
    return StreamHealth(expected_hz=options.expected_hz or None,
                        stall_after=options.stall_after or None, error_after=options.error_after)


def run_monitor(given: dict[str, Any], argv: list[str] | None = None,
                node_name: str = "revertive_monitor") -> None:
    """`revertive ros monitor`: start the node (options: command line over `~params`), spin."""
    rospy = import_rospy()
    from revertive.introspection import SkillLibrary
    from revertive.io.mapping import load_mapping
    from revertive.io.report import ImportPolicy

    rospy.init_node(node_name, argv=argv, anonymous=False)
    options = MonitorOptions.resolve(given, rospy.get_param)
    if not options.library or not options.mapping:
        raise ValidationError("the monitor needs a library and a mapping (arguments, or the "
                              "private parameters ~library and ~mapping)")
    mapping = load_mapping(options.mapping)
    policy = ImportPolicy.from_dict(mapping.policy, mapping.source).updated(
        **options.policy_changes())
    core = MonitorCore(SkillLibrary.load(options.library), mapping, policy,
                       **options.monitor_settings(), health=health_from(options))
    node = RospyMonitorNode(core, options)
    rospy.loginfo("revertive monitor: %s on %s -> %s", options.library, list(core.topics),
                  options.namespace)
    node.spin()
