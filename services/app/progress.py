"""How long work reports progress: a callback that takes one line of text.

A use case calls ``progress(text)`` after each stage, or ``progress(text, done, total)``
where it can count (poses tried, files aligned). Edges decide what to show: the CLI a
``tqdm`` bar or lines on stderr, the HTTP service a job's state.
"""

from __future__ import annotations

from typing import Protocol

__all__ = ["Progress", "silent"]


class Progress(Protocol):
    def __call__(self, text: str, done: int | None = None, total: int | None = None) -> None:
        ...


def silent(text: str, done: int | None = None, total: int | None = None) -> None:
    """A progress callback that shows nothing."""
