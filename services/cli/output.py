"""What the commands write: results on stdout, progress and warnings on stderr."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from tqdm import tqdm

from services.app.progress import Progress


def err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def out(msg: str) -> None:
    print(msg, flush=True)


def out_json(obj: Any) -> None:
    print(json.dumps(obj), flush=True)


def lines_progress(prefix: str = "") -> Progress:
    """Progress as lines on stderr."""
    def show(text: str, done: int | None = None, total: int | None = None) -> None:
        count = f" [{done}/{total}]" if done is not None and total else ""
        err(f"{prefix}{text}{count}")
    return show


@contextmanager
def bar(desc: str, unit: str, *, lines: bool = False) -> Iterator[Progress]:
    """A tqdm bar on stderr (hidden when stderr is not a terminal); with ``lines`` each
    text is also written as a line above it."""
    with tqdm(desc=desc, unit=unit, file=sys.stderr, disable=None) as b:
        def show(text: str, done: int | None = None, total: int | None = None) -> None:
            if total is not None and b.total != total:
                b.total = total
            if done is not None:
                b.update(done - b.n)
            else:
                b.set_postfix_str(text[:60])
            if lines:
                tqdm.write(text, file=sys.stdout)
        yield show
