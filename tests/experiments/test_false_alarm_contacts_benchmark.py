"""benchmarks/false_alarm_contacts.py: which flags are false alarms, and what touched before them."""

from __future__ import annotations

import pytest

from helpers.benchmarks import load_benchmark
from revertive.sim.env import Contact

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("false_alarm_contacts")


def _touch(a: str, b: str, robot: bool = True) -> Contact:
    return Contact(tuple(sorted((a, b))), 1.0, robot)


LEFT, RIGHT = ("object", "panda0_leftfinger"), ("object", "panda0_rightfinger")


def test_false_alarms_are_the_flags_outside_every_onset_window(bench):
    result = {"disturbances": [{"t": 2.0, "node": "pick"}],
              "flags": [{"t": 1.5, "skill": "pick"}, {"t": 2.4, "skill": "pick"},
                        {"t": 2.6, "skill": "pick"}, {"t": 3.5, "skill": "revert:pre_pick"}]}
    assert [f["t"] for f in bench.false_alarms(result, tolerance=1.0)] == [1.5, 3.5]
    assert bench.false_alarms({"flags": result["flags"]}) == result["flags"]


def test_contacts_are_sorted_into_the_first_class_that_applies(bench):
    held = [_touch(*LEFT), _touch(*RIGHT)]
    on_table = _touch("object", "world", robot=False)
    assert bench.classify([]) == "no contact"
    assert bench.classify([(0.0, [on_table])]) == "no contact"  # resting, untouched
    assert bench.classify([(0.0, held)]) == "object held, nothing else"
    assert bench.classify([(0.0, held + [on_table])]) == "held object on the table"
    assert bench.classify([(0.0, [_touch(*LEFT), on_table])]) == "robot on a free object"
    # a grip whose force dips for a sample is still a grip: held in all of the window
    assert bench.classify([(0.0, held), (0.1, [_touch(*LEFT)])]) == "object held, nothing else"
    assert bench.classify([(0.0, [_touch(*LEFT)]), (0.1, [_touch("hand", "object")])]) == \
        "robot on a free object"
    assert bench.classify([(0.0, held + [_touch("panda0_link5", "world")])]) == \
        "robot on the table"
    assert bench.classify([(0.0, [_touch("hand", "tool"), _touch("hand", "world")])]) == "tool"
