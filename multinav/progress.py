"""The progress lines of a command's runs (a Tune callback or the local workers feed them)."""

from __future__ import annotations

import json
import math
import os
import time

from multinav.levels import is_deep


def print_line(line: str) -> None:
    """The default sink of progress lines. A function of ours, not ``print`` itself: Tune pickles its callbacks
    (their ``Progress`` and its sink) into its experiment state, and ``builtins.print`` may have been replaced by
    then (Ray and test harnesses wrap it), which makes the original unpicklable."""
    print(line)

def failure(err: BaseException) -> tuple[str, str | None]:
    """What a failed run reports: its message, and for an error of the operating system (a full disk, a permission,
    a name too long) its (errno, message, file) as JSON, which ends the command with one line naming the file
    instead of a failure of the code."""
    message = f"{type(err).__name__}: {err}"
    if isinstance(err, OSError) and err.errno is not None:
        return message, json.dumps([err.errno, err.strerror or os.strerror(err.errno), err.filename])
    return message, None


#: Seconds between two progress lines of one run while it trains.
PROGRESS_INTERVAL = 2.0


def clock(seconds: float | None) -> str:
    """hh:mm:ss (hours past 24 too), ``?`` while unknown."""
    if seconds is None or seconds != seconds or seconds == math.inf:
        return "?"
    seconds = round(seconds)
    return f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def run_work(levels) -> list[tuple[str, int]]:
    """A run's levels and the steps each counts for in the command's ETA: a deep level's, if the run has one (the
    tabular levels above it take seconds, a deep level minutes to hours), else every level's."""
    deep = any(is_deep(level) for level in levels)
    return [(level.name, level.algorithm.total_steps if is_deep(level) or not deep else 0) for level in levels]


class Progress:
    """The progress lines of a command's runs: the first evaluation of each of a run's levels and then at most one
    line per :data:`PROGRESS_INTERVAL`, its notices, its end, and the count of runs ended.

    Each line also gives the command's ETA: the share of all its runs still to train at the rate the command has
    trained so far (shares of runs per second of wall clock since the first run reached a level that counts: Ray's
    start and the first upper levels are not the rate of hours of deep training; what resumed runs had done before
    does not count either), so that queued runs and the ones training side by side are in it; ``work`` gives each
    run's levels and the steps each counts for (:func:`run_work`), without which only ended runs count."""

    def __init__(self, total: int, log, work: dict[str, list[tuple[str, int]]] | None = None):
        self.total, self.log, self.done, self.last = total, log, 0, {}
        self.os_errors: list[list] = []  # (errno, strerror, filename) of runs that failed on the file system
        self.work, self.created, self.started = work or {}, time.monotonic(), None
        self.share: dict[str, float] = {}  # the share of each run trained so far (ended: 1), and at its first line
        self.first_share: dict[str, float] = {}

    def _trained(self, run: str, row: dict) -> None:
        levels = self.work.get(run)
        if not levels or sum(w for _, w in levels) == 0:
            return
        names = [name for name, _ in levels]
        if row.get("level") not in names:
            return
        k = names.index(row["level"])
        if levels[k][1] == 0:
            return
        if self.started is None:
            self.started = time.monotonic()
        done = sum(w for _, w in levels[:k]) + min(float(row.get("step") or 0), levels[k][1])
        self.share[run] = done / sum(w for _, w in levels)
        self.first_share.setdefault(run, self.share[run])

    def command_eta(self) -> float | None:
        """Seconds left for all the command's runs at its rate so far; None before any progress."""
        gained = sum(self.share[run] - self.first_share.get(run, 0.0) for run in self.share)
        if gained <= 0:
            return None
        elapsed = time.monotonic() - (self.created if self.started is None else self.started)
        return max(self.total - sum(self.share.values()), 0.0) * elapsed / gained

    def evaluation(self, run: str, row: dict) -> None:
        self._trained(run, row)
        now = time.monotonic()
        # Keyed by level too: a fast upper level must not hide the first line of the (deep) level below it.
        key = (run, row.get("level"))
        if now - self.last.get(key, -math.inf) < PROGRESS_INTERVAL:
            return
        self.last[key] = now
        line = (f"{run} [{self.done}/{self.total} runs done] level {row.get('level')} step {row.get('step')} "
                f"length {row.get('length_mean', float('nan')):.1f} "
                f"success {row.get('success_rate', float('nan')):.2f}")
        if "env_steps_per_s" in row:  # deep levels: the active member, training successes, speed, time left
            if row.get("members") == 2:  # with one member (plain DQN) the acting one is the output
                line += f" (active {row['active_success_rate']:.2f})"
            line += (f"; training episodes reaching the goal {row['train_successes']}/{row['train_episodes']}; "
                     f"{row['env_steps_per_s']:.0f} env steps/s, ETA {clock(row.get('eta_s'))}")
        self.log(f"{line}; command ETA {clock(self.command_eta())}")

    def notice(self, run: str, message: str) -> None:  # e.g. a damaged checkpoint passed over on resume
        self.log(f"{run}: {message}")

    def ended(self, run: str, error: str | None, os_error: str | None = None) -> None:
        """The run's end: finished (``error`` None) or failed (``os_error``: an OSError's errno, message, file)."""
        if os_error is not None:
            self.os_errors.append(json.loads(os_error))
        self.done += 1
        self.share[run] = 1.0
        self.log(f"{run}: {'done' if error is None else f'FAILED: {error}'} [{self.done}/{self.total} runs]")
