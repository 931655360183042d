"""What every module shares and imports nothing of ours: the one-line error of bad input, and reading text files.

:class:`ConfigError` is what the CLI turns into one line naming the problem and exit code 2; ``where`` is the
dotted path of a config field, a flag or a file.
"""

from __future__ import annotations

from pathlib import Path


class ConfigError(ValueError):
    """A bad config value; ``str(err)`` is ``<where>: <what>``."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}")
        self.where, self.what = where, what

    def __reduce__(self):  # copied and pickled whole (Tune copies an error a trainable's step raised)
        return type(self), (self.where, self.what)


def check(condition: bool, where: str, what: str) -> None:
    if not condition:
        raise ConfigError(where, what)


def read_utf8(path: Path) -> str:
    """A text file (a config, a map) as UTF-8; ValueError naming the first byte that is not (a file saved in
    another encoding)."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start})") from None
