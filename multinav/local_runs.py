"""The tabular runs of a command without ``--address``: here, not as Ray Tune trials.

A tabular run is a second or less of compiled kernels, while a local Ray instance and a Tune trial each take seconds
to start (REPRODUCTION.md, "Cost"). So a command runs them itself: one after the other in this process when one
worker would do (one run, or ``max_concurrent: 1``), else in worker processes, one per core, each taking the next
run as it ends one. Workers are forked, so that they start with this process's imports in milliseconds, unless
this process runs other threads (a Ray instance, say), with which a fork can deadlock: then they are spawned. A run
is the same :func:`multinav.run_store.train_run` a trial calls, so its outputs are the same.

Ctrl-C (and SIGHUP, a closed terminal) reaches a terminal's whole process group: workers ignore both (they start
with the signals blocked and then ignore them), this process ends them (SIGTERM) and the command exits with 130 (129);
the runs they were in resume when the same command runs again, as after a kill. A worker ends on SIGTERM (ours, or
one sent to the whole group with the command's) by raising SystemExit, so that the write it is in removes its
temporary file. A worker whose command is gone (SIGKILL) stops at its run's next evaluation.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from collections import deque
from multiprocessing import connection

from multinav.experiment import ExperimentConfig
from multinav.interrupts import SIGNALS, deferred, raise_if_interrupted
from multinav.progress import PROGRESS_INTERVAL, Progress, failure
from multinav.ray_session import TERMINATE_GRACE, local_cpus
from multinav.run_store import run_label, train_run


def run_local(pending: list[tuple[ExperimentConfig, int]], max_concurrent: int | None, origin: dict,
              progress: Progress) -> None:
    """Every pending run, at most ``max_concurrent`` (None: one per core) at once; ``origin`` is the provenance
    their run records get."""
    workers = min(local_cpus() if max_concurrent is None else min(max_concurrent, local_cpus()), len(pending))
    if workers <= 1:
        for exp, seed in pending:
            _run_here(exp, seed, origin, progress)
    else:
        _run_in_workers(pending, workers, origin, progress)


def _run_here(exp: ExperimentConfig, seed: int, origin: dict, progress: Progress) -> None:
    run = run_label(exp, seed)

    def report(row: dict) -> None:
        raise_if_interrupted()  # a Ctrl-C whose KeyboardInterrupt was lost stops the run at its next evaluation
        progress.evaluation(run, row)

    try:
        train_run(exp, seed, origin, report)
    except Exception as err:  # noqa: BLE001 - reported as the run's failure; the other runs go on
        progress.ended(run, *failure(err))
    else:
        progress.ended(run, None)


def start_method() -> str:
    """``fork`` if this process runs no other thread (counted by Linux, native ones too), else ``spawn``."""
    try:
        threads = len(os.listdir("/proc/self/task"))
    except OSError:  # no /proc: the threads cannot be counted
        return "spawn"
    return "fork" if threads == 1 else "spawn"


class _Worker:
    """A worker process and our end of its pipe; ``run`` is the run it is in (None: idle). ``others``: our ends of
    the other workers' pipes, which a forked child closes (else a worker would never see its pipe end)."""

    def __init__(self, context, origin: dict, others: list):
        ours, theirs = context.Pipe()
        inherited = [*others, ours] if context.get_start_method() == "fork" else []
        # Blocked here, the signals stay blocked in the child until it has its own handlers: one during its
        # start-up cannot interrupt it half way (a forked child has this process's handlers) and print a traceback.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, set(SIGNALS))
        try:
            self.process = context.Process(target=_serve, args=(theirs, os.getpid(), origin, inherited),
                                           daemon=True, name="multinav-run")
            self.process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        theirs.close()
        self.conn, self.run = ours, None

    def give(self, exp: ExperimentConfig, seed: int) -> None:
        self.run = run_label(exp, seed)  # first: if the worker has died, this run fails, it is not lost
        self.conn.send((exp, seed))


def _run_in_workers(pending: list[tuple[ExperimentConfig, int]], n_workers: int, origin: dict,
                    progress: Progress) -> None:
    context = multiprocessing.get_context(start_method())
    queue = deque(pending)
    workers: list[_Worker] = []

    def start_worker() -> _Worker:
        with deferred():  # a Ctrl-C while a worker starts waits until it is in the list of those to end
            workers.append(_Worker(context, origin, [w.conn for w in workers]))
        return workers[-1]

    try:
        for _ in range(n_workers):
            _next_run(start_worker(), queue)
        while busy := [w for w in workers if w.run is not None]:
            raise_if_interrupted()
            ready = set(connection.wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                if not {worker.conn, worker.process.sentinel} & ready or _receive(worker, queue, progress):
                    continue
                worker.process.join()  # its end of the pipe is closed: it has ended (killed, out of memory)
                if worker.run is not None:
                    progress.ended(worker.run, f"its worker process died (exit code {worker.process.exitcode})")
                    worker.run = None
                    if queue:
                        _next_run(start_worker(), queue)
    finally:
        for worker in workers:
            if worker.run is not None:  # interrupted in a run: it resumes when the command runs again
                worker.process.terminate()
            worker.conn.close()  # an idle worker sees the end of its pipe and returns
        for worker in workers:
            worker.process.join(TERMINATE_GRACE)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()


def _next_run(worker: _Worker, queue: deque) -> None:
    if queue:
        try:
            worker.give(*queue.popleft())
        except OSError:  # it has died: its run fails when the loop sees it gone
            pass


def _receive(worker: _Worker, queue: deque, progress: Progress) -> bool:
    """The worker's messages so far: progress lines, and at its run's end the next run (if any); False if the
    worker is gone."""
    try:
        while worker.conn.poll():
            kind, run, payload = worker.conn.recv()
            if kind == "evaluation":
                progress.evaluation(run, payload)
            else:
                progress.ended(run, *(payload or (None,)))  # None, or a failure's (message, OS error)
                worker.run = None
                _next_run(worker, queue)
    except (EOFError, OSError):
        return False
    return True


# ====================================================================================================== worker side
def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)  # not an Exception: the run's `except Exception` does not take it for a failure


def _serve(conn, parent: int, origin: dict, inherited: list) -> None:
    """A worker: runs as they come through ``conn``, until its other end closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, set(SIGNALS))
    for other in inherited:
        other.close()

    def send(message: tuple) -> None:
        try:
            conn.send(message)
        except OSError:  # the command is gone
            raise SystemExit(1) from None

    while True:
        try:
            exp, seed = conn.recv()
        except EOFError:
            return
        run, last = run_label(exp, seed), {}

        def report(row: dict, run=run, last=last) -> None:
            if os.getppid() != parent:  # the command was killed: nobody to run for
                raise SystemExit(1)
            now = time.monotonic()
            # The lines the command prints (each level's first, as Progress does); the rest is in evaluation.csv.
            if now - last.get(row.get("level"), -math.inf) >= PROGRESS_INTERVAL:
                last[row.get("level")] = now
                send(("evaluation", run, row))

        try:
            train_run(exp, seed, origin, report)
        except Exception as err:  # noqa: BLE001 - reported as the run's failure; the worker takes the next run
            send(("ended", run, failure(err)))
        else:
            send(("ended", run, None))
