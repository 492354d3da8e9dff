"""The progress display used by every long command.

Writes to stderr so that stdout stays clean for results. On a terminal it is a live bar; when
stderr is not a terminal (CI, pipes) it prints nothing but the final state, so logs stay short.
Set ``PANOHAIR_PROGRESS=0`` to silence it entirely (tests do).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")

_console = Console(stderr=True)


def enabled() -> bool:
    return os.environ.get("PANOHAIR_PROGRESS", "1") != "0"


@contextmanager
def progress_bar() -> Iterator[Progress]:
    """A rich Progress with the project's columns; ``add_task``/``advance`` on it as usual."""
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=_console,
        disable=not enabled(),
        transient=False,
    )
    with bar:
        yield bar


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate over ``items`` while showing progress (``total`` defaults to ``len(items)``)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with progress_bar() as bar:
        task = bar.add_task(description, total=total, status="")
        for item in items:
            yield item
            bar.advance(task)
