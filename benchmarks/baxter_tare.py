"""Leave-one-bag-out on the three Baxter bags, with and without the wrench tare (docs/presets.md).

Each bag is held out in turn; per-skill libraries with the "real-robot" preset are trained on the
other two (2 executions per skill, below the library's minimum of 3: `min_executions=2`, allowed
here because three bags are all there are) with `tare_samples` None or 10, and the held-out bag's
executions with any false alarm are counted (monitor: the preset's debounce 10, warmup 5).

    revertive import <shared>/data/baxter_pick_and_place/ --mapping baxter_tag_multimodal --out DS
    python benchmarks/baxter_tare.py DS
"""

from __future__ import annotations

import sys

from revertive.introspection import SkillLibrary
from revertive.introspection.evaluation import evaluate_library
from revertive.introspection.presets import get_preset
from revertive.io import Dataset


def main() -> None:
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    ds = Dataset.open(sys.argv[1])
    for label, tare in (("no tare", None), ("tare 10 samples", 10)):
        params = {**get_preset("real-robot").library_params(), "min_executions": 2,
                  "tare_samples": tare}
        row = []
        for test in ds.names:
            train = [n for n in ds.names if n != test]
            lib = SkillLibrary(**params).fit([ds.load(n) for n in train], trial_names=train)
            o = evaluate_library(lib, ds, [test])["overall"]
            row.append(f"{test} held out: {o['n_executions_with_false_alarm']}/"
                       f"{o['n_nominal_executions']} ({o['n_false_alarms']} flags)")
        print(f"{label:<16} " + "; ".join(row), flush=True)


if __name__ == "__main__":
    main()
