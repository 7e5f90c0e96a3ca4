"""SIGINT and SIGTERM during a run: finish the step, write a checkpoint, stop.

:class:`StopSignals` turns the first signal into a flag the stepping loop checks after each
step (:func:`mfsim.driver.run.step_and_store`), which then checkpoints and raises
:class:`RunInterrupted`; a second signal stops at once.
"""

from __future__ import annotations

import signal
import threading

from mfsim.errors import MfsimError


class RunInterrupted(MfsimError):
    """SIGINT or SIGTERM stopped the run after a checkpoint; exit code 128 + signal number."""

    def __init__(self, message: str, signum: int, step: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)
        self.signum = signum
        self.step = step


class StopSignals:
    """SIGINT / SIGTERM set a flag the loop checks after each step; a second one forces a stop
    at once (KeyboardInterrupt). Installed only in the main thread."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: int | None = None
        self._old: dict = {}

    def _handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "StopSignals":
        if self.enabled:
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
