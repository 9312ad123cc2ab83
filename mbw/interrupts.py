"""Ctrl-C that always stops ``mbw fit`` the same way, wherever it lands.

Lightning turns a ``KeyboardInterrupt`` inside ``Trainer.fit`` into ``sys.exit(1)`` (after
ignoring further Ctrl-C), the flow stage runs a nested Trainer inside the outer
one, and an interrupt that lands in a finaliser (``__del__``, a weakref callback) is printed and
swallowed by Python. Left to those, what a user sees after Ctrl-C depends on where it lands: status 1,
status 0 (the run goes on), or death by the signal. :class:`CtrlC` records the request itself:

* its SIGINT handler sets :attr:`CtrlC.requested` and raises ``KeyboardInterrupt`` as Python's
  default handler does;
* :func:`check` raises ``KeyboardInterrupt`` again while a request is pending; the bootstrap loop
  calls it between stages and batches, so an interrupt swallowed somewhere is acted on at the next
  stage boundary;
* the caller (``mbw fit``) treats any ``KeyboardInterrupt`` or ``SystemExit`` that follows a
  request as the interrupt, and reports it once.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType

#: set by the handler of an active :class:`CtrlC`; process-wide like the signal itself, so it stays
#: set after Lightning replaces the handler by ``SIG_IGN`` during its shutdown.
_REQUESTED = threading.Event()


class CtrlC:
    """Context manager installing a recording SIGINT handler (main thread only; else a no-op)."""

    def __init__(self) -> None:
        self._previous: object = None
        self._installed = False

    @property
    def requested(self) -> bool:
        """Whether Ctrl-C was pressed while this handler was installed."""
        return _REQUESTED.is_set()

    @staticmethod
    def _handler(signum: int, frame: FrameType | None) -> None:
        _REQUESTED.set()
        raise KeyboardInterrupt

    def __enter__(self) -> CtrlC:
        _REQUESTED.clear()
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handler)
            self._installed = True
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._installed:
            previous = self._previous if callable(self._previous) or self._previous in (
                signal.SIG_IGN, signal.SIG_DFL) else signal.default_int_handler
            signal.signal(signal.SIGINT, previous)  # type: ignore[arg-type]
            self._installed = False


def check() -> None:
    """Raise ``KeyboardInterrupt`` if Ctrl-C was requested under a :class:`CtrlC`: an interrupt
    that something swallowed is acted on at the caller's next stage boundary."""
    if _REQUESTED.is_set():
        raise KeyboardInterrupt
