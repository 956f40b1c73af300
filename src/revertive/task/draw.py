"""Pictures of a task graph: the current node and the revert path highlighted.

`render_ascii` and `to_dot` are pure functions of the graph and the statuses; `draw` writes a PNG
with Graphviz `dot` when it is on PATH, else with matplotlib. `statuses_from_episode` reads the
statuses off an `Episode`'s events (drawing observes the executor, never the other way round).
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path

from revertive.events import Event
from revertive.exceptions import ValidationError
from revertive.task.episode import Episode
from revertive.task.graph import TaskGraph

__all__ = ["draw", "render_ascii", "statuses_from_episode", "to_dot"]

#: Node statuses understood by the renderers, with their ASCII mark and fill colour.
STATUS_STYLE = {
    "pending": (" ", "white"),
    "running": ("*", "gold"),
    "done": ("x", "palegreen"),
    "anomaly": ("!", "salmon"),
    "revert_target": ("<", "lightskyblue"),
}


def _check_statuses(graph: TaskGraph, statuses: Mapping[str, str] | None) -> dict[str, str]:
    out = {n.name: "pending" for n in graph}
    for name, st in (statuses or {}).items():
        if name not in graph:
            raise ValidationError(f"status given for unknown node {name!r} (nodes: {list(graph.nodes)})")
        st = getattr(st, "value", st)
        st = {"SUCCESS": "done", "RUNNING": "running", "FAILURE": "anomaly", "INVALID": "anomaly"}.get(st, st)
        if st not in STATUS_STYLE:
            raise ValidationError(f"node {name!r}: unknown status {st!r} (one of {list(STATUS_STYLE)})")
        out[name] = st
    return out


def statuses_from_episode(episode: Episode, upto: float | None = None) -> tuple[dict[str, str], list[str]]:
    """Node statuses and the latest revert path (anomalous node ... target) from an episode's events.

    `upto`: only events at or before this time (s), to draw the state at one moment.
    """
    statuses: dict[str, str] = {}
    path: list[str] = []
    for e in episode.events:
        if upto is not None and e["t"] > upto:
            break
        node, kind = e.get("node"), e["type"]
        if kind == Event.NODE_START:
            statuses[node] = "running"
        elif kind == Event.NODE_DONE:
            statuses[node] = "done"
            path = []
        elif kind in (Event.ANOMALY, Event.SKILL_FAILED):
            statuses[node] = "anomaly"
        elif kind == Event.REVERT_START:
            statuses[node] = "revert_target"
    for r in episode.reverts:
        if upto is None or r["t"] <= upto:
            path = list(r["chart_path"])
            if path[-1] != r["target"]:
                path = [r["node"], r["target"]]
            if r["outcome"] == "recovered" and (upto is None or (r["t_recovered"] or 0) <= upto):
                path = []
    return statuses, path


def render_ascii(
    graph: TaskGraph,
    statuses: Mapping[str, str] | None = None,
    revert_path: Sequence[str] | None = None,
) -> str:
    """The task as text: one line per node in execution order with its status mark and dependency.

    Marks: ``[ ]`` pending, ``[*]`` running, ``[x]`` done, ``[!]`` anomaly, ``[<]`` revert target.
    A revert path (e.g. ``["place", "pre_place"]``) is printed as a last line.
    """
    st = _check_statuses(graph, statuses)
    width = max(len(n.name) for n in graph)
    lines = [f"{graph.name}"]
    order, seen = [graph.start], {graph.start}
    while graph[order[-1]].next:
        nxt = graph[order[-1]].next[0]
        if nxt in seen:
            break
        order.append(nxt)
        seen.add(nxt)
    order += [n.name for n in graph if n.name not in seen]
    for name in order:
        node = graph[name]
        dep = f"  depends on {node.depends_on}" if node.depends_on else ""
        cond = f" (stable if {node.stable_if.describe()})" if node.stable_if is not None else ""
        lines.append(f"  [{STATUS_STYLE[st[name]][0]}] {name:<{width}}{dep}{cond}")
    if revert_path:
        unknown = [n for n in revert_path if n not in graph]
        if unknown:
            raise ValidationError(f"revert path has unknown node(s) {unknown}")
        lines.append("  revert: " + " -> ".join(revert_path))
    return "\n".join(lines)


def to_dot(
    graph: TaskGraph,
    statuses: Mapping[str, str] | None = None,
    revert_path: Sequence[str] | None = None,
) -> str:
    """Graphviz source: successor edges solid, dependencies dashed, the revert path red and bold."""
    st = _check_statuses(graph, statuses)
    on_path = set(zip(revert_path or [], (revert_path or [])[1:], strict=False))
    lines = [f'digraph "{graph.name}" {{', "  rankdir=LR;", '  node [shape=box, style="rounded,filled"];']
    for n in graph:
        pen = ", penwidth=3" if st[n.name] in ("running", "anomaly") else ""
        lines.append(f'  "{n.name}" [fillcolor="{STATUS_STYLE[st[n.name]][1]}"{pen}];')
    for n in graph:
        for s in n.next:
            lines.append(f'  "{n.name}" -> "{s}";')
        if n.depends_on:
            hot = (n.name, n.depends_on) in on_path
            colour = 'color="red", penwidth=2.5' if hot else 'color="gray40"'
            label = f'label="{n.stable_if.describe()}?", ' if n.stable_if is not None else ""
            lines.append(f'  "{n.name}" -> "{n.depends_on}" [style=dashed, constraint=false, {label}{colour}];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def draw(
    graph: TaskGraph,
    path: str | Path,
    statuses: Mapping[str, str] | None = None,
    revert_path: Sequence[str] | None = None,
    *,
    engine: str = "auto",
) -> Path:
    """Write a PNG of the graph; `engine` "dot", "matplotlib" or "auto" (dot if installed)."""
    path = Path(path)
    if engine not in ("auto", "dot", "matplotlib"):
        raise ValidationError(f"engine must be 'auto', 'dot' or 'matplotlib', got {engine!r}")
    dot = shutil.which("dot")
    if engine == "dot" and dot is None:
        raise ValidationError("engine='dot' but Graphviz `dot` is not on PATH")
    if dot is not None and engine != "matplotlib":
        src = to_dot(graph, statuses, revert_path)
        subprocess.run([dot, "-Tpng", "-o", str(path)], input=src.encode(), check=True, capture_output=True)
        return path
    return _draw_matplotlib(graph, path, _check_statuses(graph, statuses), revert_path or [])


def _draw_matplotlib(graph: TaskGraph, path: Path, st: dict[str, str], revert_path: Sequence[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    order = [graph.start]
    while graph[order[-1]].next and graph[order[-1]].next[0] not in order:
        order.append(graph[order[-1]].next[0])
    order += [n.name for n in graph if n.name not in order]
    x = {name: 2.2 * i for i, name in enumerate(order)}
    fig, ax = plt.subplots(figsize=(1.9 * len(order) + 1, 2.8))
    for name in order:
        fill = STATUS_STYLE[st[name]][1]
        lw = 3 if st[name] in ("running", "anomaly") else 1
        ax.add_patch(FancyBboxPatch((x[name] - 0.9, -0.3), 1.8, 0.6, boxstyle="round,pad=0.05",
                                    facecolor=fill, edgecolor="black", linewidth=lw))
        ax.text(x[name], 0, name, ha="center", va="center", fontsize=8)
    on_path = set(zip(revert_path, list(revert_path)[1:], strict=False))
    for n in graph:
        for s in n.next:
            ax.add_patch(FancyArrowPatch((x[n.name] + 0.95, 0), (x[s] - 0.95, 0), arrowstyle="-|>",
                                         mutation_scale=12, color="black"))
        if n.depends_on:
            hot = (n.name, n.depends_on) in on_path
            ax.add_patch(FancyArrowPatch((x[n.name], 0.35), (x[n.depends_on], 0.35),
                                         connectionstyle="arc3,rad=0.35", arrowstyle="-|>",
                                         mutation_scale=12, linestyle="--",
                                         color="red" if hot else "gray", linewidth=2.5 if hot else 1))
    ax.set_xlim(-1.2, x[order[-1]] + 1.2)
    ax.set_ylim(-0.8, 1.9)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"{graph.name}: dashed = depends on; red = revert path", fontsize=9)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
