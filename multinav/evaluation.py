"""Evaluation logs and crash-safe file writing.

Every file a run writes goes through :func:`atomic_write_bytes`: a temporary file in the same directory, fsync, then
``os.replace``. A run killed at any instant leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import csv
import io
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from multinav.config import ConfigError, check

#: Columns every level logs; tabular levels add the exact ones (see TABULAR_COLUMNS).
COLUMNS = ["step", "total_step", "length_mean", "length_std", "success_rate", "return_mean"]
#: exact_length / exact_value: expected episode length and discounted return (within the time limit) of the current
#: greedy policy on the level's known model; optimal_*: the same of the optimal policy.
TABULAR_COLUMNS = COLUMNS + ["exact_length", "optimal_length", "exact_value", "optimal_value"]


#: The name of :func:`atomic_write_bytes`' temporary file: ``.<name>.<mkstemp's 8 random characters>.tmp``.
TEMPORARY_NAME = re.compile(r"\..+\.[a-z0-9_]{8}\.tmp")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename is None:  # e.g. a full disk met by write or fsync: say where
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def save_arrays(folder: Path, arrays: dict[str, np.ndarray]) -> None:
    """Each array to ``<folder>/<name>.npy``, atomically."""
    for name, array in arrays.items():
        buf = io.BytesIO()
        np.save(buf, array)
        atomic_write_bytes(Path(folder) / f"{name}.npy", buf.getvalue())


class EvaluationLog:
    """evaluation.csv of one level: one row per evaluation; :meth:`write` persists all rows atomically.

    Tabular levels write once at the end (a level takes seconds and restarts as a whole); deep levels write after
    every evaluation, next to their checkpoints.
    """

    def __init__(self, path: Path, columns: list[str], resume: bool = False):
        self.path, self.columns = Path(path), list(columns)
        self.rows: list[dict] = read_csv(self.path) if resume and self.path.exists() else []

    def append(self, row: dict) -> None:
        missing = [c for c in self.columns if c not in row]
        if missing:
            raise KeyError(f"evaluation row lacks {missing}")
        self.rows.append({c: row[c] for c in self.columns})

    def write(self) -> None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())


def read_csv(path: Path, columns: tuple[str, ...] | list[str] = ()) -> list[dict]:
    """Rows of a CSV written by :class:`EvaluationLog` (every value a number), parsed; ``columns`` must be there.

    A file without a header or rows, with a row of the wrong width, a value that is not a number or a required
    column missing is a :class:`~multinav.config.ConfigError` naming the file (our writes are atomic, so such a
    file was damaged from outside: nothing below should index into it)."""
    where = str(path)
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            lines = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ConfigError(where, f"cannot read this log: {err}") from None
    check(bool(header), where, "empty log (no header): damaged; delete the run's directory to retrain it")
    missing = [c for c in columns if c not in header]
    check(not missing, where, f"damaged log: no column {', '.join(missing)}")
    check(bool(lines), where, "log without rows: damaged; delete the run's directory to retrain it")
    rows = []
    for number, line in enumerate(lines, 2):
        check(len(line) == len(header), where, f"damaged log: line {number} has {len(line)} fields, "
              f"the header {len(header)}")
        row = {k: _number(v) for k, v in zip(header, line)}
        bad = [c for c, v in row.items() if isinstance(v, str)]
        check(not bad, where, f"damaged log: line {number} has no number in {', '.join(bad)}")
        rows.append(row)
    return rows


def _number(text: str) -> float | int | str:
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def episode_header(episode: int, episodes: int) -> str:
    """The line before a rendered episode's frames (hundreds of frames look alike: where one ends must show)."""
    return f"===== episode {episode + 1}/{episodes} ====="


def episode_footer(episode: int, episodes: int, length: int, success: bool) -> str:
    return f"===== end of episode {episode + 1}/{episodes}: {length} steps, " \
           f"{'task done' if success else 'truncated at the time limit'} ====="
