"""Result tables for the terminal that stay readable in a narrow one."""

from __future__ import annotations

from typing import Sequence

from rich.console import Console
from rich.table import Table


def result_table(title: str, headers: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1,
                 console: Console | None = None) -> Table:
    """One row per entry, or, where that is wider than the terminal, one column per entry (a metric per row).

    Why: a bench's dozen columns squeezed into 80 characters show as "fi… ob… 19…" (a log under nohup, a
    laptop's terminal); its few entries side by side, a metric a line, keep every figure whole."""
    wide = Table(title=title)
    for i, h in enumerate(headers):
        wide.add_column(h, justify="left" if i < left else "right")
    for r in rows:
        wide.add_row(*r)
    if console is None or not rows:
        return wide
    natural = console.measure(wide, options=console.options.update(max_width=10**4)).maximum
    if natural <= console.width:
        return wide
    tall = Table(title=title)
    tall.add_column(headers[0], justify="left")
    for r in rows:
        tall.add_column(str(r[0]), justify="right")
    for i, h in enumerate(headers[1:], start=1):
        tall.add_row(h, *(str(r[i]) if i < len(r) else "" for r in rows))
    tall_w = console.measure(tall, options=console.options.update(max_width=10**4)).maximum
    return tall if tall_w < natural else wide
