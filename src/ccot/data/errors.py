"""The loader's one exception type: every message names the file (and line) and what was expected."""

from __future__ import annotations

from pathlib import Path


class DataError(ValueError):
    """Bad DeepAccident input. ``str(err)`` reads ``<path>[:<line>]: <what was expected>``."""

    def __init__(self, path: Path | str, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.reason = message
        where = f"{self.path}:{line}" if line is not None else str(self.path)
        super().__init__(f"{where}: {message}")
