"""revertive.task: task graphs, the dependency chart, the recovery executor and its policies.

Pictures live in `revertive.task.draw` (`render_ascii`, `to_dot`, `draw`).
"""

from revertive.task.episode import OUTCOMES, Episode
from revertive.task.executor import (
    ESCALATE_AFTER,
    REVERT_PREFIX,
    STILL_FOR,
    STILL_SPEED,
    Executor,
    revert_skill_name,
)
from revertive.task.graph import (
    GRIPPER,
    DependencyChart,
    Held,
    Near,
    TaskGraph,
    TaskNode,
    Upright,
    load_task,
    parse_task,
    revert_target,
)
from revertive.task.policies import (
    POLICIES,
    LearnedRevertPolicy,
    NoRecoveryPolicy,
    Policy,
    RecoveryPolicy,
    Response,
    RestartPolicy,
    RetryPolicy,
    RevertPolicy,
    StopPolicy,
    candidate_targets,
    make_policy,
)
from revertive.taskspec import GoalSpec, NodeSpec, TaskSpec, load_task_spec, parse_task_spec

__all__ = [
    "ESCALATE_AFTER",
    "OUTCOMES",
    "POLICIES",
    "REVERT_PREFIX",
    "STILL_FOR",
    "STILL_SPEED",
    "DependencyChart",
    "Episode",
    "Executor",
    "GRIPPER",
    "GoalSpec",
    "Held",
    "LearnedRevertPolicy",
    "Near",
    "NoRecoveryPolicy",
    "NodeSpec",
    "Policy",
    "RecoveryPolicy",
    "Response",
    "RestartPolicy",
    "RetryPolicy",
    "RevertPolicy",
    "StopPolicy",
    "TaskGraph",
    "TaskNode",
    "Upright",
    "TaskSpec",
    "candidate_targets",
    "load_task",
    "load_task_spec",
    "make_policy",
    "parse_task",
    "parse_task_spec",
    "revert_skill_name",
    "revert_target",
]
