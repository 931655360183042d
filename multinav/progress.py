"""The progress lines of a command's runs (a Tune callback or the local workers feed them)."""

from __future__ import annotations

import json
import math
import os
import time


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


class Progress:
    """The progress lines of a command's runs: the first evaluation of each of a run's levels and then at most one
    line per :data:`PROGRESS_INTERVAL`, its notices, its end, and the count of runs ended."""

    def __init__(self, total: int, log):
        self.total, self.log, self.done, self.last = total, log, 0, {}
        self.os_errors: list[list] = []  # (errno, strerror, filename) of runs that failed on the file system

    def evaluation(self, run: str, row: dict) -> None:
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
            eta = row.get("eta_s")
            if row.get("members") == 2:  # with one member (plain DQN) the acting one is the output
                line += f" (active {row['active_success_rate']:.2f})"
            line += (f"; training episodes reaching the goal {row['train_successes']}/"
                     f"{row['train_episodes']}; {row['env_steps_per_s']:.0f} env steps/s, ETA "
                     f"{'?' if eta is None or eta != eta else time.strftime('%H:%M:%S', time.gmtime(eta))}")
        self.log(line)

    def notice(self, run: str, message: str) -> None:  # e.g. a damaged checkpoint passed over on resume
        self.log(f"{run}: {message}")

    def ended(self, run: str, error: str | None, os_error: str | None = None) -> None:
        """The run's end: finished (``error`` None) or failed (``os_error``: an OSError's errno, message, file)."""
        if os_error is not None:
            self.os_errors.append(json.loads(os_error))
        self.done += 1
        self.log(f"{run}: {'done' if error is None else f'FAILED: {error}'} [{self.done}/{self.total} runs]")
