"""Rich progress bars that can be switched off (for tests and non-interactive runs): one bar
(`progress_bar`) and the epochs-and-batches pair of a training run (`EpochProgress`)."""

from __future__ import annotations

from contextlib import contextmanager

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn


class _Bar:
    def __init__(self, progress: Progress | None, task):
        self._p = progress
        self._t = task

    def advance(self, n: int = 1) -> None:
        if self._p is not None:
            self._p.advance(self._t, n)

    def describe(self, text: str) -> None:
        if self._p is not None:
            self._p.update(self._t, description=text)


@contextmanager
def progress_bar(description: str, total: int, enabled: bool = True):
    if not enabled:
        yield _Bar(None, None)
        return
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*cols, transient=False) as p:
        yield _Bar(p, p.add_task(description, total=total))


class EpochProgress:
    """Two rich bars for a training run, epochs (with the live losses) and the batches of the
    current epoch, on stderr; nothing when disabled."""

    def __init__(self, enabled: bool, label: str, total: int, done: int):
        self.enabled = enabled
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import TimeElapsedColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.progress.start()
        self.epochs = self.progress.add_task(label, total=total, completed=done, info="")
        self.batches = self.progress.add_task("  batches", total=1, info="", visible=False)

    def start_epoch(self, n_batches: int) -> None:
        if self.enabled:
            self.progress.reset(self.batches, total=n_batches, visible=True, info="")

    def batch(self, loss: float) -> None:
        if self.enabled:
            self.progress.update(self.batches, advance=1, info=f"loss {loss:.3e}")

    def end_epoch(self, epoch: int, train: float, val: float, best: float) -> None:
        if self.enabled:
            self.progress.update(self.epochs, completed=epoch,
                                 info=f"train {train:.3e}  val {val:.3e}  best {best:.3e}")

    def close(self) -> None:
        if self.enabled:
            self.progress.update(self.batches, visible=False)
            self.progress.stop()
