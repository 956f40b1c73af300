"""The layers of docs/architecture.md as seen at run time: importing a low layer loads nothing of
the layers above it (the static check is `lint-imports`, run with the tests)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _loaded_after(module: str) -> set[str]:
    """The revertive modules a fresh interpreter holds after `import module`."""
    code = (f"import json, sys; import {module}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('revertive'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout))


@pytest.mark.parametrize(("module", "forbidden"), [
    ("revertive.sim", ("revertive.introspection", "revertive.models", "revertive.task",
                       "revertive.skills", "revertive.experiments")),
    ("revertive.io", ("revertive.introspection", "revertive.models", "revertive.sim")),
    ("revertive.verdict", ("revertive.introspection", "revertive.task")),
    ("revertive.taskspec", ("revertive.task", "revertive.sim")),
])
def test_importing_a_layer_loads_nothing_above_it(module, forbidden):
    loaded = _loaded_after(module)
    assert module in loaded
    above = sorted(m for m in loaded if any(m == f or m.startswith(f + ".") for f in forbidden))
    assert above == [], f"import {module} loaded {above}"
