"""Rich progress bars and tables shared by every long-running command."""

from __future__ import annotations

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

console = Console(stderr=True)  # progress, notes, warnings, errors
results = Console()  # result tables: stdout, so `neudon eval RUN > metrics.txt` keeps them


class SecondsPerItColumn(ProgressColumn):
    """s/it (or it/s when fast), the figure users of training tools look for."""

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        if not speed:
            return Text("-- s/it", style="progress.data.speed")
        if speed >= 1:
            return Text(f"{speed:.2f} it/s", style="progress.data.speed")
        return Text(f"{1.0 / speed:.2f} s/it", style="progress.data.speed")


def make_progress(transient: bool = False) -> Progress:
    """A progress bar with count, s/it, elapsed and ETA; tasks may carry a `status` field."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        SecondsPerItColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console,
        transient=transient,
    )
