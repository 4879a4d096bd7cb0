"""File I/O of the evaluation stage: records in, generations / per-sample rows / summaries out."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ccot.jsonl import read_records


def load_records(dataset: str | Path, split: str = "val", limit: int | None = None) -> list[dict[str, Any]]:
    """Records of ``DIR/<split>.jsonl`` (or of a ``.jsonl`` / ``.json`` file given directly).

    Raises:
        FileNotFoundError: neither the file nor ``DIR/<split>.jsonl`` exists.
    """
    path = Path(dataset)
    if path.is_dir():
        path = path / f"{split}.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"no records at {path}; pass dataset=DIR holding {split}.jsonl (ccot build output)")
    if path.suffix == ".json":
        recs = json.loads(path.read_text(encoding="utf-8"))
    else:
        recs = read_records(path)
    return recs[: int(limit)] if limit else recs


def read_generations(path: str | Path) -> dict[str, str]:
    """``{id: text}`` of a generations JSONL file.

    Only an unterminated last line (a run interrupted mid-write) is skipped; any other line that is
    not a ``{"id", "text"}`` object is an error naming the file and line.

    Raises:
        ValueError: a malformed complete line.
    """
    out: dict[str, str] = {}
    p = Path(path)
    if not p.is_file():
        return out
    text = p.read_text(encoding="utf-8")
    lines = text.split("\n")
    complete = lines[:-1]  # the piece after the last newline is empty or an interrupted write
    for lineno, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f"{p}:{lineno}: not a JSON object ({err}); expected {{\"id\": ..., \"text\": ...}}") from None
        if not isinstance(row, dict) or "id" not in row or "text" not in row:
            raise ValueError(f"{p}:{lineno}: expected an object with \"id\" and \"text\", got {line[:80]!r}")
        out[str(row["id"])] = row["text"]
    return out


def append_generations(path: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Append ``{"id", "text"}`` rows and flush, so that an interrupted run loses at most a batch.

    An unterminated last line left by an interrupted write is cut off first, so the new rows
    start on a line of their own.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.is_file() and p.stat().st_size:
        data = p.read_bytes()
        if not data.endswith(b"\n"):
            with p.open("r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)
    with p.open("a", encoding="utf-8") as f:
        for row in rows:
            f.write(json.dumps({"id": row["id"], "text": row["text"]}, ensure_ascii=False) + "\n")
        f.flush()


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def write_jsonl(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", encoding="utf-8") as f:
        for row in rows:
            f.write(json.dumps(_clean(row), ensure_ascii=False) + "\n")


def write_json(path: str | Path, obj: Any) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_clean(obj), indent=2, ensure_ascii=False) + "\n", encoding="utf-8")


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]
