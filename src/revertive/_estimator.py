"""The estimator protocol of models, detectors and `SkillLibrary`, and the registry of kinds.

As in scikit-learn's `BaseEstimator`: the hyperparameters are the constructor's parameters, stored
unmodified under their own names, so `get_params` / `set_params` need no per-class code and
`sklearn.base.clone` works on every estimator. A `Registry` maps the short kind names used in
files and options ("hmm", "f2", ...) to classes; an unknown name is an error listing the known ones.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from revertive.exceptions import ValidationError

__all__ = ["BaseEstimator", "Registry"]

T = TypeVar("T")


class BaseEstimator:
    """Hyperparameters from the constructor signature; `get_params`, `set_params`, `clone`."""

    @classmethod
    def _get_param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        kinds = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
        return [p.name for p in sig.parameters.values() if p.name != "self" and p.kind not in kinds]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Hyperparameters as given to `__init__`; with `deep`, also those of nested estimators
        (as "name__param")."""
        out: dict[str, Any] = {}
        for name in self._get_param_names():
            value = getattr(self, name)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{name}__{k}", v) for k, v in value.get_params(deep=True).items())
            out[name] = value
        return out

    def set_params(self, **params: Any) -> BaseEstimator:
        """Set hyperparameters ("name__param" reaches into a nested estimator); returns self."""
        valid = self._get_param_names()
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            name, sep, sub = key.partition("__")
            if name not in valid:
                raise ValidationError(
                    f"unknown parameter {name!r} for {type(self).__name__}; valid: {sorted(valid)}"
                )
            if sep:
                nested.setdefault(name, {})[sub] = value
            else:
                setattr(self, name, value)
        for name, sub_params in nested.items():
            getattr(self, name).set_params(**sub_params)
        return self

    def clone(self) -> BaseEstimator:
        """An unfitted estimator with copies of the same hyperparameters (`sklearn.base.clone`)."""
        params = {k: copy.deepcopy(v) for k, v in self.get_params(deep=False).items()}
        return type(self)(**params)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params(deep=False).items())
        return f"{type(self).__name__}({args})"


class Registry:
    """Kind name -> class, filled by the `register(kind)` class decorator.

    Parameters
    ----------
    what : str
        What the kinds are ("model", "detector"), for error messages.
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self._classes: dict[str, type] = {}

    def register(self, kind: str) -> Callable[[type[T]], type[T]]:
        def decorate(cls: type[T]) -> type[T]:
            if kind in self._classes and self._classes[kind] is not cls:
                raise ValueError(f"{self.what} kind {kind!r} is already {self._classes[kind]!r}")
            self._classes[kind] = cls
            cls.kind = kind
            return cls
        return decorate

    def __getitem__(self, kind: str) -> type:
        if kind not in self._classes:
            raise ValidationError(f"unknown {self.what} kind {kind!r}; expected one of {sorted(self)}")
        return self._classes[kind]

    def __contains__(self, kind: object) -> bool:
        return kind in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def __len__(self) -> int:
        return len(self._classes)

    def class_named(self, name: str) -> type | None:
        """The registered class called `name` (files name models by class), or None."""
        return next((c for c in self._classes.values() if c.__name__ == name), None)

    def classes(self) -> dict[str, type]:
        """A copy of the kind -> class mapping."""
        return dict(self._classes)

    def make(self, kind: str, **params: Any) -> Any:
        """An unfitted instance of `kind`; bad parameters raise `ValidationError` naming it."""
        cls = self[kind]
        try:
            return cls(**params)
        except TypeError as exc:
            raise ValidationError(f"bad parameters for {self.what} {kind!r} ({cls.__name__}): {exc}"
                                  ) from None
