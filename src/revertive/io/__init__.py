"""revertive.io: the real-robot data path.

A `Dataset` is a folder of trials (Parquet, one file per `Recording`, plus a JSON manifest).
`read_bag` (ROS 1 / ROS 2 via `rosbags`) and `read_csv` import recordings through a TOML
`Mapping` (topics and fields -> channels and skill label) under an `ImportPolicy`, and return
an `ImportReport` that accounts for every message. `import_source` fills a dataset from files.

`revertive.io.stream` (`StreamMonitor`, `parse_sample`, `udp_lines`, `fd_lines`) feeds live
samples to a monitor and writes verdicts and alarm events; `revertive.io.mcap_log` (`McapLog`,
`write_episode`, `read_log`, `replay_lines`) logs sessions and episodes as MCAP; and
`revertive.io.evaluation` (`evaluate_library`, `leave_one_out_evaluation`) scores a
`SkillLibrary` on a dataset. They load on first use.
"""

from importlib import import_module
from typing import Any

from revertive.io.csvfile import read_csv, write_csv
from revertive.io.dataset import (
    Dataset,
    Split,
    TrialInfo,
    anomaly_event,
    anomaly_labels,
)
from revertive.io.importer import find_sources, import_source, read_recording
from revertive.io.mapping import Mapping, SkillField, TopicMapping, load_mapping, shipped_mappings
from revertive.io.report import ImportPolicy, ImportReport
from revertive.io.rosbag import read_bag
from revertive.io.summary import format_summary, summarize

_LAZY = {
    "StreamMonitor": "stream",
    "StreamRateError": "stream",
    "StreamSample": "stream",
    "fd_lines": "stream",
    "parse_sample": "stream",
    "udp_lines": "stream",
    "verdict_json": "stream",
    "McapLog": "mcap_log",
    "read_log": "mcap_log",
    "replay_lines": "mcap_log",
    "write_episode": "mcap_log",
    "evaluate_library": "evaluation",
    "leave_one_out_evaluation": "evaluation",
    "format_evaluation": "evaluation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(f"revertive.io.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'revertive.io' has no attribute {name!r}")


__all__ = [
    "Dataset",
    "ImportPolicy",
    "ImportReport",
    "Mapping",
    "SkillField",
    "Split",
    "TopicMapping",
    "TrialInfo",
    "anomaly_event",
    "anomaly_labels",
    "find_sources",
    "format_summary",
    "import_source",
    "load_mapping",
    "read_bag",
    "read_csv",
    "read_recording",
    "shipped_mappings",
    "summarize",
    "write_csv",
    *_LAZY,
]
