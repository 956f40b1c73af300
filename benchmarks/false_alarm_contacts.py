"""What the robot touched before each false alarm of a campaign (issue 20, item 4).

The campaigns' ground truth holds only the injected collisions (`SimEnv.disturbance_log`), so a
flag raised when the hand meets an object a push left in its way, or when a revert presses a held
object onto the table, counts as a false alarm. This re-runs every disturbed trial of the
results directories (`RESULTS`, from `revertive reproduce`) that has a false alarm, with the
simulator's contacts read at each sample (`SimEnv.contacts`: pairs of bodies pressing with more
than 0.1 N), and sorts each false alarm by what touched in the `--window` seconds before it:

- "tool": the simulator's tool on the robot (a strike);
- "robot on the table": an arm link, the hand or a finger on the world (table, floor);
- "held object on the table": an object both fingers hold (at some sample of the window) touching
  the world;
- "robot on a free object": the robot touching a task object it does not hold in both fingers;
- "object held, nothing else": both fingers on the object, which touches nothing else;
- "no contact": the robot touches nothing.

The first that applies wins, in that order. A re-run must reproduce the recorded flags (the
campaigns are deterministic); a trial whose flags differ is reported and left out.

    python benchmarks/false_alarm_contacts.py RESULTS_DIR [RESULTS_DIR ...] [--window 0.5]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from revertive.experiments.campaign import TrialSpec, load_records
from revertive.experiments.scoring import DEFAULT_TOLERANCE_S, spec_policy
from revertive.experiments.trial import simulated_trial
from revertive.introspection.metrics import false_alarm_mask
from revertive.sim._assets import FINGER_BODIES
from revertive.sim.env import ROBOT_BODIES

CLASSES = ("tool", "robot on the table", "held object on the table", "robot on a free object",
           "object held, nothing else", "no contact")


def false_alarms(result: dict, tolerance: float = DEFAULT_TOLERANCE_S) -> list[dict]:
    """The flags of a trial result outside every disturbance's [onset, onset + tolerance]."""
    flags = result.get("flags", [])
    onsets = [float(d["t"]) for d in result.get("disturbances", [])]
    mask = false_alarm_mask(onsets, [float(f["t"]) for f in flags], tolerance)
    return [f for f, fa in zip(flags, mask, strict=True) if fa]


def classify(samples: list[tuple[float, list]]) -> str:
    """The class (`CLASSES`) of the contacts of `samples` [(t, contacts)], see the module doc.
    An object both fingers touched at some sample of the window counts as held in all of it (a
    grip whose force dips below the threshold for a sample is still a grip)."""
    found: set[str] = set()
    held: set[str] = set()
    touched: set[str] = set()
    on_table: set[str] = set()
    for _, contacts in samples:
        pairs = {c.bodies for c in contacts}
        robot = [c for c in contacts if c.robot]
        objects = {b for c in robot for b in c.bodies if b not in (*ROBOT_BODIES, "world", "tool")}
        touched |= objects
        held |= {o for o in objects if all(tuple(sorted((o, f))) in pairs for f in FINGER_BODIES)}
        on_table |= {b for pair in pairs if "world" in pair for b in pair}
        if any("tool" in c.bodies for c in robot):
            found.add("tool")
        if any("world" in c.bodies for c in robot):
            found.add("robot on the table")
    if held & on_table:
        found.add("held object on the table")
    if touched - held:
        found.add("robot on a free object")
    if held:
        found.add("object held, nothing else")
    return next((c for c in CLASSES if c in found), "no contact")


def _prepared(run: Path) -> dict:
    out = {}
    for path in sorted((run / "artefacts").glob("*/prepared.json")):
        prepared = json.loads(path.read_text())
        out[prepared["task"]] = prepared
    return out


def contacts_of_false_alarms(run: Path, window: float, tolerance: float = DEFAULT_TOLERANCE_S):
    """Yields (trial id, flag, class) for each false alarm of the disturbed trials in `run`,
    and (trial id, None, reason) for a trial whose re-run does not reproduce its flags."""
    context = {"prepared": _prepared(run)}
    for rec in load_records(run):
        result, spec = rec["result"], rec["spec"]
        if not result.get("disturbances") or spec_policy(spec) == "none":
            continue
        if not false_alarms(result, tolerance):
            continue
        seen: list[tuple[float, list]] = []

        def watch(env, seen=seen):
            env.add_sample_callback(lambda obs: seen.append((float(obs.t), env.contacts())))

        again = simulated_trial(TrialSpec(**{**spec, "seed_key": tuple(spec["seed_key"])}),
                                {**context, "on_scene": watch})
        if [f["t"] for f in again["flags"]] != [f["t"] for f in result["flags"]]:
            yield spec["trial_id"], None, "the re-run's flags differ from the record's"
            continue
        times = np.array([t for t, _ in seen])
        for flag in false_alarms(again, tolerance):
            t = float(flag["t"])
            lo, hi = np.searchsorted(times, [t - window, t + 1e-9])
            yield spec["trial_id"], flag, classify(seen[lo:hi])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", type=Path, nargs="+")
    ap.add_argument("--window", type=float, default=0.5, help="s before each flag (default 0.5)")
    args = ap.parse_args()
    table: Counter = Counter()
    trials: dict[str, set] = {}
    for run in args.results:
        for trial, flag, what in contacts_of_false_alarms(run, args.window):
            if flag is None:
                print(f"{run} {trial}: {what}; left out")
                continue
            print(f"{trial} {flag['skill']} t={flag['t']:.3f}: {what}")
            kind = "revert" if str(flag["skill"]).startswith("revert:") else "node"
            table[(str(flag["skill"]), what)] += 1
            trials.setdefault(trial, set()).add((kind, what))
    print(f"\nfalse alarms by flagged skill and what touched in the {args.window:g} s before them")
    print("| flagged skill | " + " | ".join(CLASSES) + " |")
    print("|---|" + "---|" * len(CLASSES))
    for skill in sorted({s for s, _ in table}):
        print(f"| `{skill}` | " + " | ".join(str(table[(skill, c)]) for c in CLASSES) + " |")
    contact = [t for t, kinds in trials.items()
               if all(w not in ("no contact", "object held, nothing else") for _, w in kinds)]
    print(f"\n{len(trials)} disturbed trials with a false alarm; in {len(contact)} every false alarm "
          "followed a contact of the robot or of a held object with something other than the "
          "grip (the first four classes; planned or not, this does not say)")


if __name__ == "__main__":
    main()
