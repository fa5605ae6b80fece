"""Stop signals are the server's: a Ctrl-C or a SIGTERM to the whole process group stops the server, which
stops its children itself.

A terminal sends SIGINT to its whole foreground process group, and systemd (KillMode=control-group) its
SIGTERM to every process of the unit: the server and each worker and decoder process it spawned. The server
drains and then stops its children; a child that took the signal too would die at once (a
``KeyboardInterrupt`` traceback, a plan in flight lost) and be "replaced" during the shutdown. So the stop
signals are blocked in the thread that starts a child (the mask survives fork and exec, so a signal that
comes while the child imports stays pending in it), and the child ignores them before unblocking them (the
pending one is then discarded). Only the standard library here: the children call it first.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

STOP = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def starting() -> Iterator[None]:
    """The stop signals blocked in this thread while it starts a child (which inherits the mask); the server
    itself still gets them, in another thread or once this ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def leave_to_the_server(*signals: signal.Signals) -> None:
    """In a child: ``signals`` ignored from now on (one pending since its start discarded); the other stop
    signals unblocked, with their default action."""
    for sig in signals:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP)
