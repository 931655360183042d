"""Ctrl-C (SIGINT), SIGTERM (`kill`, `timeout`, a service manager) and SIGHUP (a closed terminal) during a command:
recorded, so that none is lost, and raised where it is safe, as a KeyboardInterrupt whichever it was (the command
then exits with 128 + the first one's number: 130, 143, 129).

Python's default handler raises KeyboardInterrupt in whatever Python code runs next, and some code discards it: an
at-fork hook (logging's ``_releaseLock`` runs in the parent after each fork ``ray.init`` makes to start Ray's
processes; measured: 3 of 200 SIGINTs sent during such forks were lost), a ``__del__`` or a weakref callback
("Exception ignored in ..." on stderr). The command then went on and ended with exit 0. Tune's own handler (which
makes ``Tuner.fit()`` stop the trials and return as if they had ended) is disabled where Tune runs
(``TUNE_DISABLE_SIGINT_HANDLER``), so this one is the only one. ``ray.init`` installs SIGTERM handlers of its own
(Python's ``sys.exit(15)``, then its core worker's, which prints a multi-line stack dump and aborts):
:func:`reclaimed` puts ours back after it.

Here every such signal is counted. Outside a :func:`deferred` region it is also raised at once, as by the default
SIGINT handler. Inside one (Ray's start-up, Tune's loop, the end of Ray's processes: code that a KeyboardInterrupt at
an arbitrary line would leave half-done, or lose) the first signal is only recorded, and raised at the region's safe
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


#: The signals that interrupt a command, each as Ctrl-C does.
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _State:
    count = 0  # signals received during the current command
    depth = 0  # nesting of deferred regions
    first: int | None = None  # the first signal received
    active = False  # our handlers are installed (inside command(), on the main thread)


def _on_signal(signum, frame) -> None:
    _State.count += 1
    if _State.first is None:
        _State.first = signum
    if not _State.depth or _State.count > 1:
        raise KeyboardInterrupt


def received() -> signal.Signals:
    """The signal that interrupted the command: the first one received (SIGINT for a KeyboardInterrupt raised
    without one, as Python's own handler would)."""
    return signal.Signals(_State.first or signal.SIGINT)


@contextmanager
def reclaimed() -> Iterator[None]:
    """Around code that installs signal handlers of its own (``ray.init``): ours again when it returns or fails, and
    the ``sys.exit(SIGTERM)`` of Ray's Python handler, for a SIGTERM received meanwhile, counted as ours."""
    try:
        yield
    except SystemExit as err:
        if not _State.active or err.code != signal.SIGTERM:
            raise
        _State.count += 1
        _State.first = _State.first or signal.SIGTERM
        raise KeyboardInterrupt from None
    finally:
        if _State.active:
            for signum in SIGNALS:
                signal.signal(signum, _on_signal)


def raise_if_interrupted() -> None:
    """A safe point: KeyboardInterrupt if a SIGINT was received (and perhaps lost)."""
    if _State.count:
        raise KeyboardInterrupt


@contextmanager
def command() -> Iterator[None]:
    """Our handler of :data:`SIGNALS` for the duration of one command (the previous ones afterwards). Off the main
    thread, where Python does not allow handlers, nothing changes."""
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
    _State.first = None
    previous = {signum: signal.signal(signum, _on_signal) for signum in SIGNALS}
    _State.active = True
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        sys.unraisablehook = previous_hook
        _State.count = _State.depth = 0
        _State.first, _State.active = None, False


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
