"""Ctrl-C (SIGINT) during a command: recorded, so that it is never lost, and raised where it is safe.

Python's default handler raises KeyboardInterrupt in whatever Python code runs next, and some code discards it: an
at-fork hook (logging's ``_releaseLock`` runs in the parent after each fork ``ray.init`` makes to start Ray's
processes; measured: 3 of 200 SIGINTs sent during such forks were lost), a ``__del__`` or a weakref callback
("Exception ignored in ..." on stderr). The command then went on and ended with exit 0. Tune's own handler (which
makes ``Tuner.fit()`` stop the trials and return as if they had ended) is disabled where Tune runs
(``TUNE_DISABLE_SIGINT_HANDLER``), so this one is the only one.

Here every SIGINT is counted. Outside a :func:`deferred` region it is also raised at once, as by the default
handler. Inside one (Ray's start-up, Tune's loop, the end of Ray's processes: code that a KeyboardInterrupt at an
arbitrary line would leave half-done, or lose) the first SIGINT is only recorded, and raised at the region's safe
points (:func:`raise_if_interrupted`: between two steps of Tune's loop, after ``ray.init``) or when the region ends;
a second one raises at once (the user insists). :func:`command` checks the count once more when the command returns,
so a KeyboardInterrupt lost anywhere still ends the command as interrupted.
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from typing import Iterator


class _State:
    count = 0  # SIGINTs received during the current command
    depth = 0  # nesting of deferred regions


def _on_sigint(signum, frame) -> None:
    _State.count += 1
    if not _State.depth or _State.count > 1:
        raise KeyboardInterrupt


def raise_if_interrupted() -> None:
    """A safe point: KeyboardInterrupt if a SIGINT was received (and perhaps lost)."""
    if _State.count:
        raise KeyboardInterrupt


@contextmanager
def command() -> Iterator[None]:
    """Our SIGINT handler for the duration of one command (the previous one afterwards). Off the main thread,
    where Python does not allow handlers, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous_hook = sys.unraisablehook

    def unraisable(report) -> None:
        # A KeyboardInterrupt that a finalizer or an at-fork hook discarded is counted already: not printed as a
        # traceback, the command ends as interrupted all the same.
        if not issubclass(report.exc_type, KeyboardInterrupt):
            previous_hook(report)

    _State.count = _State.depth = 0
    previous = signal.signal(signal.SIGINT, _on_sigint)
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook
        _State.count = _State.depth = 0


@contextmanager
def deferred() -> Iterator[None]:
    """A region where the first SIGINT waits for a safe point (see the module docstring). Entered with a SIGINT
    already recorded, it raises before its body runs; left normally with one recorded, it raises then."""
    raise_if_interrupted()
    _State.depth += 1
    try:
        yield
    finally:
        _State.depth -= 1
    raise_if_interrupted()
