"""The value introspection hands to the executor at every sample (re-exported for callers not yet
moved to `revertive.verdict`, where the contract lives)."""

from revertive.verdict import Monitor, Verdict

__all__ = ["Monitor", "Verdict"]
