"""Stop on SIGINT/SIGTERM without taking a lock inside the signal handler.

A Python signal handler runs in the main thread between two bytecodes, which may be while that thread holds a
lock: `threading.Event.wait()` re-takes its condition's lock on the way out, for one. A handler that calls
`Event.set()` (or logs, or prints) at that moment waits for that lock forever. This happened: a service that
never exited on SIGTERM, its main thread in `Event.set` under `Event.wait` (CI, test_service.py).

So the handler here does nothing in Python. CPython's C-level handler writes the signal number to a wakeup fd
(async-signal-safe), and a thread of ours reads it and calls back, like any other thread would.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """While open, each of ``signals`` calls ``callback(signum)`` on the thread "umi-signals".

    ``in_handler(signum)``, if given, runs inside the handler itself, in the main thread: it must take no lock
    (reading a flag and raising are fine; `umi record` raises KeyboardInterrupt on a second Ctrl-C).
    Open it from the main thread (Python installs handlers only there); one per process at a time, since a process
    has one wakeup fd.
    """

    def __init__(self, callback: Callable[[int], None], signals: Iterable[int] = STOP_SIGNALS,
                 in_handler: Callable[[int], None] | None = None) -> None:
        self._callback = callback
        self._signals = tuple(signals)
        self._closing = False
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)  # the C handler must never block on a full pipe
        try:
            self._previous_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        except ValueError:  # not the main thread
            os.close(self._read_fd)
            os.close(self._write_fd)
            raise

        def _handler(signum, _frame):
            if in_handler is not None:
                in_handler(signum)

        self._previous = {s: signal.signal(s, _handler) for s in self._signals}
        self._thread = threading.Thread(target=self._watch, name="umi-signals", daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while True:
            data = os.read(self._read_fd, 64)
            if self._closing or not data:
                return
            for signum in data:  # the wakeup fd gets every handled signal: pass on ours only
                if signum in self._signals:
                    self._callback(signum)

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        signal.set_wakeup_fd(self._previous_fd)
        os.write(self._write_fd, b"\0")  # no signal is 0: it only wakes the watcher, which sees _closing
        if threading.current_thread() is not self._thread:
            self._thread.join()
        os.close(self._read_fd)
        os.close(self._write_fd)

    def __enter__(self) -> StopSignals:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
