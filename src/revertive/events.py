"""The names of the executor's episode events: one definition for every module that writes or
reads them (the executor, recordings, drawing, scoring, datasets).

`Event` is a `StrEnum`, so each member equals its JSON string (``Event.NODE_START ==
"node_start"``): episodes and recordings written before this module existed read back unchanged.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["REVERT_PREFIX", "SEGMENT_STARTS", "Event"]

#: Prefix of the executor's skill labels of revert motions ("revert:<target>"), in episodes,
#: recordings and libraries alike.
REVERT_PREFIX = "revert:"


class Event(StrEnum):
    """The "type" of one entry of `Episode.events` (and of a `Recording`'s events)."""

    NODE_START = "node_start"
    NODE_DONE = "node_done"
    ANOMALY = "anomaly"
    ANOMALY_IGNORED = "anomaly_ignored"  # a flag under a policy that does not act on flags
    SKILL_FAILED = "skill_failed"
    REVERT_START = "revert_start"
    REVERT_LEG = "revert_leg"
    REVERT_EXTENDED = "revert_extended"
    REVERT_DONE = "revert_done"
    STAND_UP_START = "stand_up_start"
    STAND_UP_LEG = "stand_up_leg"
    STAND_UP_DONE = "stand_up_done"
    STAND_UP_MISSED = "stand_up_missed"
    STAND_UP_UNAVAILABLE = "stand_up_unavailable"
    INTROSPECTION_UNAVAILABLE = "introspection_unavailable"
    SETTLE_TIMEOUT = "settle_timeout"
    STILL_TIMEOUT = "still_timeout"  # the hand was still moving when `Executor.still_timeout` ran out
    GOAL_UNREACHABLE = "goal_unreachable"
    PRECONDITION_FAILED = "precondition_failed"
    RECOVERY_FAILED = "recovery_failed"
    ANOMALY_STOPPED = "anomaly_stopped"
    REFLEX_STOP = "reflex_stop"  # the robot's collision reflex ended the episode
    REFLEX_IN_HOLD = "reflex_in_hold"  # a reflex while the robot holds after an anomaly: the same incident
    TIMEOUT = "timeout"
    END = "end"


#: Events that start a motion segment with its own goal ("goal" on node_start, "revert_pose" on
#: the revert legs): what `Recording.segment_goals` reads.
SEGMENT_STARTS = (Event.NODE_START, Event.REVERT_START, Event.REVERT_LEG)
