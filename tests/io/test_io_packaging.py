"""Packaging: import, train, evaluate and monitor work without the simulator stack (`sim` extra).

Each check runs in a fresh interpreter, so modules imported by other tests do not count.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

from _io_helpers import smooth_trial

from revertive.io import Dataset

SIM = ("mujoco", "gymnasium_robotics", "movement_primitives")


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=300, check=False)


def test_introspection_io_and_the_train_command_do_not_import_the_simulator(tmp_path):
    ds = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    proc = _run(f"""
        import sys
        import revertive.introspection, revertive.io
        from revertive.cli import app
        try:
            app(["-q", "train", {str(tmp_path / "ds")!r}, "--out", {str(tmp_path / "lib")!r},
                 "--model", "hmm", "--model-param", "n_states=2", "--model-param", "n_iter=5"])
        except SystemExit as exc:
            assert exc.code in (0, None), exc.code
        loaded = sorted({{m.split(".")[0] for m in sys.modules}} & set({SIM!r}))
        print("loaded:", loaded)
    """)
    assert proc.returncode == 0, proc.stderr
    assert "loaded: []" in proc.stdout, proc.stdout
    assert (tmp_path / "lib" / "manifest.json").is_file()


def test_simulator_without_the_extra_names_it():
    proc = _run("""
        import importlib.util
        real = importlib.util.find_spec  # as if mujoco were not installed
        importlib.util.find_spec = lambda name, *a: None if name == "mujoco" else real(name, *a)
        from revertive._extras import MissingExtraError
        try:
            import revertive.sim
        except MissingExtraError as exc:
            print("error:", exc)
    """)
    assert proc.returncode == 0, proc.stderr
    assert "needs mujoco, not installed: pip install 'revertive[sim]'" in proc.stdout


def test_live_view_without_the_extra_names_it():
    proc = _run("""
        import importlib.util
        real = importlib.util.find_spec  # as if foxglove-sdk were not installed
        importlib.util.find_spec = lambda name, *a: None if name == "foxglove" else real(name, *a)
        from revertive._extras import MissingExtraError
        from revertive.io.live_view import LiveView
        try:
            LiveView(port=0)
        except MissingExtraError as exc:
            print("error:", exc)
    """)
    assert proc.returncode == 0, proc.stderr
    assert "needs foxglove-sdk, not installed: pip install 'revertive[live]'" in proc.stdout
