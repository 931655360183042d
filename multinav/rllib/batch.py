"""Seeds of a deep experiment trained together: one process, one stacked module, one Tune trial (``batch_seeds``).

:func:`run_batch` runs each seed's whole run (its run record, its upper tabular levels, ``finished.json``) in a
thread of its own, exactly as that run alone would. A seed's deep level does not train in its thread:
:func:`run_level` hands the level's context to the batch and waits. Once every seed of the batch
has arrived at that level or ended before it (finished in an earlier attempt, failed), the calling thread trains the
arrived seeds together (:func:`multinav.rllib.algorithm.train_levels`: one trainer and one stacked module, each seed its
own env, replay, random streams, evaluations and checkpoints in its own run directory) and hands each seed its
result; the seeds' threads then finish their runs. Reports made in the seeds' threads (their tabular levels) are
passed on by the calling thread, the one Tune's session belongs to (its report is not thread-safe).
"""

from __future__ import annotations

import threading
from typing import Any, Callable

from multinav.levels import LevelContext, LevelResult
from multinav.rllib.algorithm import train_levels

_local = threading.local()


def current_batch() -> "Batch | None":
    """The batch the calling thread's run belongs to, if any."""
    return getattr(_local, "batch", None)


def run_level(ctx: LevelContext) -> LevelResult:
    """Train (or resume) the deep level of ``ctx``; evaluations go to ``ctx.report`` and ``logs_dir``. Inside a batch
    of seeds (this module) the level trains with the other seeds of the batch."""
    batch = current_batch()
    if batch is not None:
        return batch.train(ctx)
    return train_levels([ctx])[0]


class Batch:
    """Where the seeds' threads meet: the contexts waiting at a deep level, their results, forwarded reports."""

    def __init__(self, size: int):
        self.owner = threading.current_thread()
        self.lock = threading.Condition()
        self.running = size  # seed threads not ended
        self.waiting: dict[int, Any] = {}  # seed index -> LevelContext of the deep level it waits at
        self.results: dict[int, Any] = {}  # seed index -> LevelResult or the exception of the batch's training
        self.reports: list[tuple[Callable[[dict], None], dict]] = []

    def train(self, ctx) -> Any:
        """In a seed's thread: wait for the batch to train ``ctx``'s level with the other seeds; its result."""
        index = _local.index
        with self.lock:
            self.waiting[index] = ctx
            self.lock.notify_all()
            self.lock.wait_for(lambda: index in self.results)
            outcome = self.results.pop(index)
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome

    def forwarding(self, report: Callable[[dict], None]) -> Callable[[dict], None]:
        """``report`` called in the owner's thread: directly there, queued for it from a seed's thread."""
        def forward(row: dict) -> None:
            if threading.current_thread() is self.owner:
                report(row)
            else:
                with self.lock:
                    self.reports.append((report, row))
                    self.lock.notify_all()

        return forward

    def serve(self) -> None:
        """In the owner's thread, until every seed thread has ended: pass reports on, train the seeds waiting."""
        while True:
            with self.lock:
                self.lock.wait_for(lambda: self.reports or self.running == 0
                                   or (self.waiting and len(self.waiting) == self.running))
                reports, self.reports = self.reports, []
                ready = dict(self.waiting) if len(self.waiting) == self.running else {}
                ended = self.running == 0
            for report, row in reports:
                report(row)
            if ready:
                by_level: dict[str, list[int]] = {}
                for index, ctx in sorted(ready.items()):
                    by_level.setdefault(ctx.level.name, []).append(index)
                outcomes: dict[int, Any] = {}
                for indices in by_level.values():
                    try:
                        for index, result in zip(indices, train_levels([ready[i] for i in indices])):
                            outcomes[index] = result
                    except Exception as err:  # noqa: BLE001 - every seed of the failed training fails with it
                        outcomes.update((index, err) for index in indices)
                with self.lock:
                    for index in ready:
                        del self.waiting[index]
                    self.results.update(outcomes)
                    self.lock.notify_all()
            elif ended and not reports:
                return


def run_batch(jobs: list[tuple[Callable[[Callable[[dict], None]], None], Callable[[dict], None]]]) \
        -> list[BaseException | None]:
    """Run each ``job(report)`` (one seed's whole run, reporting through ``report``) in its own thread, their deep
    levels trained together; each job's exception, or None."""
    batch = Batch(len(jobs))
    errors: list[BaseException | None] = [None] * len(jobs)

    def body(index: int, job, report) -> None:
        _local.batch, _local.index = batch, index
        try:
            job(batch.forwarding(report))
        except BaseException as err:  # noqa: BLE001 - the caller reports it as this seed's failure
            errors[index] = err
        finally:
            with batch.lock:
                batch.running -= 1
                batch.lock.notify_all()

    threads = [threading.Thread(target=body, args=(i, job, report), name=f"multinav-seed-{i}", daemon=True)
               for i, (job, report) in enumerate(jobs)]
    for thread in threads:
        thread.start()
    batch.serve()
    for thread in threads:
        thread.join()
    return errors
