"""JSONL reading and writing shared by the stages: every error names the file and the line.

Records are written with orjson (:func:`dumps_line`): compact, deterministic, numpy arrays as
nested lists, NaN as ``null``; the labeller keeps its rollout blocks as numpy arrays for that.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import orjson

_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_APPEND_NEWLINE


def dumps_line(obj: Any) -> bytes:
    """One JSONL line (UTF-8 bytes with the trailing newline): numpy arrays as lists, NaN/inf as null.

    Raises:
        TypeError: a value JSON cannot hold (orjson names its type).
    """
    return orjson.dumps(obj, option=_ORJSON_OPTIONS)


def read_records(path: str | Path) -> list[dict[str, Any]]:
    """The JSON objects of a JSONL file, one per non-empty line.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line is not valid JSON (file and line number named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"records file not found: {path} (build it with `ccot build ... out_dir=DIR`)")
    records = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{lineno}: not valid JSON ({exc})") from exc
    return records
