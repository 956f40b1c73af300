"""Kill -9 a small simulated campaign twice, resume it, and compare its trial records byte for
byte with an uninterrupted run of the same configuration.

    python benchmarks/campaign_kill_resume.py RESULTS_DIR [--trials 3] [--seed 13]

RESULTS_DIR is a results directory whose `artefacts/pick_and_place` a campaign prepared (its
libraries are reused; nothing is trained). Every start claims its results directory as
`revertive reproduce` does (`claim_results_dir`: configuration and code checked, code.json kept).
Prints the wall time of each run, the comparison and the code identities recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_RUN = """
import json, sys
from pathlib import Path
from revertive.experiments.campaign import run_campaign
from revertive.experiments.conditions import CampaignPlan
from revertive.experiments.provenance import RUNTIME_CODE_KEY
from revertive.experiments.reproduce import claim_results_dir
from revertive.experiments.trial import simulated_trial
prepared, out, n, seed = json.loads(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
plan = CampaignPlan(tasks=("pick_and_place",), models=(prepared["model"],), seed=seed,
                    trials={("pick_and_place", "human", "one_per_node"): n})
out.mkdir(parents=True, exist_ok=True)
code = claim_results_dir(out, plan)[-1]  # every start checks (and a resume keeps) the code
run_campaign(plan.specs(), simulated_trial, out, n_workers=1, progress=False,
             context={"prepared": {"pick_and_place": prepared["task"]}},
             runtime_extra={RUNTIME_CODE_KEY: code["source_hash"]})
"""


def _count(out: Path) -> int:
    d = out / "trials"
    return len(list(d.glob("*.json"))) if d.is_dir() else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=13)
    args = ap.parse_args()
    task = json.loads((args.results / "artefacts" / "pick_and_place" / "prepared.json").read_text())
    model = sorted(task["libraries"])[0]
    payload = json.dumps({"task": task, "model": model})
    work = Path(tempfile.mkdtemp(prefix="kill-resume-"))

    def start(out: Path) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", _RUN, payload, str(out), str(args.trials),
                                 str(args.seed)], env=os.environ.copy())

    t0 = time.perf_counter()
    assert start(work / "straight").wait() == 0
    print(f"uninterrupted: {_count(work / 'straight')} records in {time.perf_counter() - t0:.0f} s")
    out, total = work / "killed", _count(work / "straight")
    t0 = time.perf_counter()
    for k in range(2):
        proc, before = start(out), _count(out)
        while _count(out) < before + 1 and proc.poll() is None:
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        print(f"kill {k + 1}: {_count(out)} of {total} records on disk")
    assert start(out).wait() == 0
    print(f"killed twice and resumed: {time.perf_counter() - t0:.0f} s")
    names = sorted(p.name for p in (work / "straight" / "trials").glob("*.json"))
    same = [(out / "trials" / n).read_bytes() == (work / "straight" / "trials" / n).read_bytes()
            for n in names]
    print(f"records identical byte for byte: {sum(same)} / {len(names)}"
          + ("" if sorted(p.name for p in (out / "trials").glob("*.json")) == names
             else " (the sets of records differ)"))
    codes = json.loads((out / "code.json").read_text())["code"]
    stamps = {json.loads(p.read_text()).get("code") for p in (out / "runtime").glob("*.json")}
    print(f"code identities in code.json after 3 starts: {len(codes)}; source hashes in the "
          f"runtime side files: {sorted(map(str, stamps))}")


if __name__ == "__main__":
    main()
