"""pbdlab's error root, the errors of bad parameters and of unfitted models.

Every error pbdlab raises on purpose derives from :class:`PbdlabError`, so an edge (the CLI,
the HTTP service) turns any of them into one line without a traceback. The root lives in
``learning/``, the bottom layer that imports nothing of ours, so that every package may import
it without ``learning/`` importing anything outside itself.
"""

from __future__ import annotations

__all__ = ["NotFittedError", "ParameterError", "PbdlabError"]


class PbdlabError(Exception):
    """Root of every error pbdlab raises on purpose; edges print it as one line."""


class ParameterError(PbdlabError, ValueError):
    """A parameter or input value is out of its range or of the wrong kind.

    The message names the parameter (the estimator's or the request's field, never a command
    line flag) and the value found.
    """


class NotFittedError(PbdlabError, ValueError, AttributeError):
    """An estimator was used before ``fit`` or ``from_arrays``; the message names its class.

    Its bases are those of scikit-learn's ``NotFittedError`` (``ValueError``,
    ``AttributeError``), without importing scikit-learn: every pbdlab process imports this
    module, and scikit-learn costs about 2 s to import.
    """
