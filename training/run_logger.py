"""rsl-rl's logger for runs that call ``learn()`` in chunks (:func:`training.train.train`).

rsl-rl opens its log writer at the start of every ``learn()`` call and closes it at the end;
a run that learns one iteration at a time (to check its time budget) would open a new event
file per iteration. This logger opens the writer once and keeps it for the run, flushes after
every logged iteration (a run stopped by its time limit loses no curve), and keeps the last
iteration's losses for the run summary.
"""

from __future__ import annotations

from rsl_rl.utils.logger import Logger


class RunLogger(Logger):
    """:class:`rsl_rl.utils.logger.Logger` with one writer per run, flushed every iteration."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.last_losses: dict[str, float] = {}
        """The losses of the last logged iteration."""

    def init_logging_writer(self) -> None:
        if self.writer is None:  # opened by the first learn() call only
            super().init_logging_writer()

    def stop_logging_writer(self) -> None:
        """Kept open: the writer lives as long as the run (closed by ``train``)."""

    def log(self, *args, **kwargs):
        self.last_losses = dict(kwargs.get("loss_dict", {}))
        out = super().log(*args, **kwargs)
        if self.writer is not None:
            self.writer.flush()
        return out
