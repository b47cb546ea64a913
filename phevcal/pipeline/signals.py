"""SIGTERM handled like Ctrl-C.

A pipeline killed with SIGTERM (``kill PID``, a batch scheduler's time limit, ``timeout``, a
container stop) must leave the tracking store as Ctrl-C does: the running stage and the pipeline
run marked ``interrupted``, the pool workers stopped, a non-zero exit, and a rerun that resumes.
Python's default for SIGTERM is to die on the spot, leaving runs marked ``running``; inside
``sigterm_as_interrupt()`` it raises ``Terminated`` (a ``KeyboardInterrupt``) in the main thread
instead, so every ``except KeyboardInterrupt`` path that handles Ctrl-C handles it too.
"""

from __future__ import annotations

import contextlib
import signal
import threading

EXIT_SIGINT = 130          # 128 + SIGINT
EXIT_SIGTERM = 143         # 128 + SIGTERM

_received: list[int] = []


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process gets SIGTERM."""


def received_sigterm() -> bool:
    return bool(_received)


def describe(exc: BaseException | None = None) -> str:
    """'SIGTERM' or 'Ctrl-C': what interrupted the run."""
    return "SIGTERM" if isinstance(exc, Terminated) or _received else "Ctrl-C"


def _handler(signum, frame):
    _received.append(signum)
    raise Terminated()


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises ``Terminated``; the previous handler is restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()
    old = signal.signal(signal.SIGTERM, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
