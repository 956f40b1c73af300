"""revertive.io: the real-robot data path.

A `Dataset` is a folder of trials (Parquet, one file per `Recording`, plus a JSON manifest).
`read_bag` (ROS 1 / ROS 2 via `rosbags`) and `read_csv` import recordings through a TOML
`Mapping` (topics and fields -> channels and skill label) under an `ImportPolicy`, and return
an `ImportReport` that accounts for every message. `import_source` fills a dataset from files.

`revertive.io.stream` (`StreamMonitor`, `parse_sample`, `udp_lines`, `fd_lines`) feeds live
samples to any `revertive.verdict.Monitor` and writes verdicts (and alarm events, given an
`AlarmTracker`); `revertive.io.mcap_log` (`McapLog`, `write_episode`, `read_log`,
`replay_lines`) logs sessions and episodes as MCAP, and `revertive.io.live_view` serves them to
Foxglove live. Scoring a `SkillLibrary` on a dataset is introspection's job
(`revertive.introspection.evaluation`).
"""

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
from revertive.io.mcap_log import McapLog, read_log, replay_lines, write_episode
from revertive.io.report import ImportPolicy, ImportReport
from revertive.io.rosbag import read_bag
from revertive.io.stream import (
    StreamMonitor,
    StreamRateError,
    StreamSample,
    fd_lines,
    parse_sample,
    udp_lines,
    verdict_json,
)
from revertive.io.summary import format_summary, summarize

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
    "McapLog",
    "StreamMonitor",
    "StreamRateError",
    "StreamSample",
    "fd_lines",
    "parse_sample",
    "read_log",
    "replay_lines",
    "udp_lines",
    "verdict_json",
    "write_episode",
]
