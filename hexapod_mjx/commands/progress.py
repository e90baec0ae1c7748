"""A long command's progress on stderr: a rich bar on a terminal, one line per update otherwise.

stdout stays the command's JSON. ``hexapod walk`` shows compiling, then the seconds simulated;
``hexapod tune`` the generations against its budget; a log (CI, a pipe) gets the same as lines
prefixed with the command's name.
"""

from __future__ import annotations

import sys


class Progress:
    """Progress of one command towards `total` (in `unit`: "s simulated", "s of budget", ...).

    Use as a context manager; `phase` names what runs now (e.g. "compiling"), `update` moves the
    bar to `completed` with a line of `info`. Not `shown` (the processes of a run other than
    process 0), it shows nothing.
    """

    def __init__(self, command: str, total: float, unit: str, shown: bool = True):
        from rich.console import Console
        from rich.progress import BarColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as Bar

        self.command, self.total, self.unit, self.shown = command, total, unit, shown
        self.console = Console(stderr=True)
        self.live = shown and self.console.is_terminal
        self.bar = Bar(
            TextColumn(f"[bold]{command}"),
            BarColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=self.console,
            disable=not self.live,
        )
        self.task = self.bar.add_task(command, total=total, info="")

    def __enter__(self) -> Progress:
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def phase(self, text: str) -> None:
        """What runs now, before any progress (compiling, loading)."""
        self.bar.update(self.task, info=text)
        if not self.live:
            self.line(text)

    def update(self, completed: float, info: str = "") -> None:
        """`completed` of `total` done; `info` is shown beside the bar (or on the line)."""
        self.bar.update(self.task, completed=completed, info=info)
        if not self.live:
            done = f"{completed:.1f} / {self.total:g} {self.unit}"
            self.line(f"{done}  {info}" if info else done)

    def line(self, text: str) -> None:
        """A line on stderr, prefixed with the command's name (printed above a live bar)."""
        if not self.shown:
            return
        if self.live:
            self.console.print(f"[{self.command}] {text}")
        else:
            print(f"[{self.command}] {text}", file=sys.stderr, flush=True)
