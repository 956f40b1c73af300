"""The test tiers (README, "Run the tests"): fast unit tests, simulator tests (`sim`), `slow`.

Each tier has its own per-test timeout (pytest-timeout), so a hung test fails with a traceback
instead of stalling CI; a test's own `@pytest.mark.timeout` wins. The limits are caps against
hangs on a loaded 2-core machine, not speed targets.
"""

from __future__ import annotations

import pytest

#: Per-test timeout (s) by tier, the slowest tier a test is in deciding.
TIER_TIMEOUT_S = {"slow": 1800, "sim": 600, "fast": 180}


def tier(item: pytest.Item) -> str:
    """The tier of a collected test: "slow", "sim" or "fast"."""
    for name in ("slow", "sim"):
        if item.get_closest_marker(name) is not None:
            return name
    return "fast"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(TIER_TIMEOUT_S[tier(item)]))
