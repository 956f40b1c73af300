"""Which code made a results directory's records, and the check that a resume runs the same code.

A code identity (`code_identity`) is what makes a record: revertive's source files (a SHA-256
over every file of the imported package, `source_hash`), its version, and the versions of the
libraries whose numerics shape a record (`RESULT_DEPENDENCIES`). The git commit and whether the
package's files differ from it are kept too when the package is a git checkout, to name the
code to a reader, but they are not compared: a commit that changes only docs or tests makes the
same records, an edited tree keeps its commit, and campaigns also run from exported trees
without git (docs/campaign_config.md, "Which code made the records").

A results directory keeps the identities that wrote to it in `code.json` (`CODE_FORMAT`), in
order, each with the number of records on disk when it arrived; every record's runtime side file
names the source hash that made it (`RUNTIME_CODE_KEY`).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from revertive._persist import read_versioned_json
from revertive.exceptions import ValidationError

__all__ = ["CODE_FORMAT", "CODE_VERSION", "RESULT_DEPENDENCIES", "RUNTIME_CODE_KEY",
           "code_differences", "code_identity", "describe_code", "git_state", "read_code_history",
           "source_hash"]

CODE_FORMAT, CODE_VERSION = "revertive.CodeProvenance", 1
#: Distributions whose versions are part of a code identity (their numerics shape records).
RESULT_DEPENDENCIES = ("numpy", "scipy", "scikit-learn", "hmmlearn", "numba", "mujoco",
                       "movement_primitives")
#: Identity fields a resume compares (the rest only names the code).
COMPARED = ("source_hash", "python", "dependencies")
#: Key of the source hash in each record's runtime side file.
RUNTIME_CODE_KEY = "code"


def source_hash(package_dir: str | Path) -> str:
    """16 hex digits of a SHA-256 over every file under `package_dir` (relative path and bytes,
    in sorted order), leaving out `__pycache__`, compiled and hidden files."""
    root = Path(package_dir)
    if not root.is_dir():
        raise ValidationError(f"{root}: not a directory (expected a package's sources)")
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root)
        if any(part == "__pycache__" or part.startswith(".") for part in rel.parts) \
                or path.suffix in (".pyc", ".pyo"):
            continue
        data = path.read_bytes()
        h.update(f"{rel.as_posix()}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:16]


def _git(args: list[str], cwd: Path) -> str | None:
    # without GIT_DIR & co. (set in git hooks): the repository is the one holding `cwd`
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    try:
        run = subprocess.run(["git", *args], capture_output=True, text=True, cwd=cwd, timeout=10,
                             env=env)
    except (OSError, subprocess.SubprocessError):
        return None
    return run.stdout if run.returncode == 0 else None


def git_state(package_dir: str | Path) -> dict | None:
    """{"commit": full hash, "dirty": whether files under `package_dir` differ from it (untracked
    ones included)} when `package_dir` is tracked in a git checkout; else None (an exported tree,
    an installed wheel, or a package that merely sits inside someone else's repository)."""
    root = Path(package_dir).resolve()
    commit = _git(["rev-parse", "HEAD"], root)
    tracked = _git(["ls-files", "--", "."], root)
    if not commit or not tracked:
        return None
    status = _git(["--no-optional-locks", "status", "--porcelain", "--", "."], root)
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def code_identity() -> dict:
    """The identity of the code running now (see the module docstring)."""
    import revertive

    package = Path(revertive.__file__).parent
    git = git_state(package) or {"commit": None, "dirty": None}
    return {"revertive": revertive.__version__, "source_hash": source_hash(package),
            "commit": git["commit"], "dirty": git["dirty"], "python": sys.version.split()[0],
            "dependencies": {d: _version(d) for d in RESULT_DEPENDENCIES}}


def describe_code(identity: dict | None) -> str:
    """One line naming a code identity, e.g. "revertive 0.1.0, commit f7e21e1 (edited), sources
    1a2b3c4d5e6f7a8b"."""
    if not identity or not identity.get("source_hash"):
        return "unrecorded code (a revertive from before results directories recorded it)"
    commit = identity.get("commit")
    where = ("not a git checkout" if not commit else f"commit {commit[:12]}"
             + (" (edited)" if identity.get("dirty") else ""))
    return f"revertive {identity.get('revertive')}, {where}, sources {identity['source_hash']}"


def code_differences(recorded: dict | None, current: dict) -> list[str]:
    """"field: recorded -> current" for every compared field that differs (all of them when
    nothing was recorded)."""
    recorded = recorded or {}
    out = []
    for key in COMPARED:
        a, b = recorded.get(key), current.get(key)
        if key == "dependencies":
            a, b = a or {}, b or {}
            out += [f"{d}: {a.get(d)} -> {b.get(d)}" for d in sorted(set(a) | set(b))
                    if a.get(d) != b.get(d)]
        elif a != b:
            out.append(f"{key}: {a} -> {b}")
    return out


def read_code_history(path: Path) -> list[dict]:
    """The identities recorded in a results directory's `code.json`, oldest first."""
    d = read_versioned_json(path.read_text(), str(path), CODE_FORMAT, CODE_VERSION,
                            "a results directory's code provenance")
    history = d.get("code")
    if not isinstance(history, list) or not history or not all(isinstance(h, dict) for h in history):
        raise ValidationError(f"{path}: field 'code' must be a non-empty list of code identities")
    return history
