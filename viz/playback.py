"""Play/pause, quiet GUI updates and the animation loop that the dashboards share.

A dashboard mixes in :class:`Playback` and provides:

* ``self._lock`` (a ``threading.RLock``: the loop and the GUI callbacks both take it),
  ``self._stop`` (a ``threading.Event``), ``self._playing``, ``self._syncing`` and
  ``self.errors`` (a list);
* ``_advance(period_s)``: one animation tick (called under the lock while playing);
* ``_status(text)``: the panel line that reports an error of a tick.

Its animation thread runs ``self._animate_every(period_s)``.
"""

from __future__ import annotations


class Playback:
    """Play/pause state and the animation loop of a dashboard (see the module docstring)."""

    def play(self) -> None:
        """Start the animation."""
        self._playing = True

    def pause(self) -> None:
        """Stop the animation at the frame shown."""
        self._playing = False

    @property
    def playing(self) -> bool:
        """Whether the animation runs."""
        return self._playing

    def _set_quiet(self, handle, value) -> None:
        """Set a GUI value without re-entering its callback (``_syncing`` mutes callbacks)."""
        with self._lock:  # the animation thread sets values quietly too
            self._syncing = True
            try:
                handle.value = value
            finally:
                self._syncing = False

    def _advance(self, period_s: float) -> None:
        raise NotImplementedError

    def _animate_every(self, period_s: float) -> None:
        """Advance every ``period_s`` while playing until ``_stop`` is set; a failing tick is
        reported in the panel and the loop goes on."""
        while not self._stop.wait(period_s):
            if not self._playing:
                continue
            try:
                with self._lock:
                    self._advance(period_s)
            except Exception as err:  # noqa: BLE001 - keep animating; report in the panel
                self.errors.append(f"{type(err).__name__}: {err}")
                self._status(f"**error** {type(err).__name__}: {err}")
