"""Exceptions shared by every part of revertive."""


class RevertiveError(Exception):
    """Base class of revertive's own errors."""


class ValidationError(RevertiveError, ValueError):
    """Bad user input: the message names the offending item, its shape and the problem."""


class ParameterError(ValidationError):
    """A hyperparameter of the wrong type or out of range: deterministic, so never retried."""


class NotFittedError(RevertiveError, AttributeError):
    """An estimator was used before `fit` (or `load`)."""


class FileFormatError(RevertiveError, ValueError):
    """A model, library or dataset file is corrupted, truncated, foreign or of an unknown version."""


class StaleArtefactError(ValidationError):
    """A cached artefact was made otherwise than this code would make it: reusing it would mix
    the two silently. The message names the artefact, the difference and the folder to delete."""


class ImpossibleSequenceError(RevertiveError, ArithmeticError):
    """A sequence has no probability under a model's parameters (every path through its states
    has weight 0: in training under the current variational parameters, or in scoring a sample
    whose density underflows to 0): the message names the sequence."""
