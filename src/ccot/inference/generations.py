"""``generations.jsonl`` and its stamp: read, append, resume.

Generations files (one ``{"id", "text"}`` object per line) are read as bytes:

- a last line without a trailing newline is parsed when it is a complete row (a file written by
  another tool), and counted as an interrupted write otherwise (also when the cut falls inside a
  UTF-8 character); a resumed run cuts such a tail at the last newline byte before appending;
- any other line that is not a row is an error naming the file and line; a repeated id is an
  error naming both lines (never "the last one wins");
- a row nested deeper than the JSON parser can follow (a hostile file: 100,000 brackets) is no
  ``RecursionError``: its id is read from the line and the row is kept as an error (``errors``,
  naming the file and line), which scoring counts as a ``score_error``; a line without a readable
  id is an error naming the file and line;
- a sidecar ``<file>.stamp.json`` records which model, adapter, variant and decoding settings
  wrote the file (:func:`generation_stamp`); resuming under a different stamp is refused. The
  stamp also holds the dataset manifest's hash and a hash of every sample's prompt (its messages
  and image files' sizes): a resumed run regenerates the samples whose prompt changed;
- across processes each rank appends to its own shard, ``generations.rank<R>.jsonl`` with its own
  stamp (:func:`shard_path`), and rank 0 folds the shards into the one file, in the dataset's order
  (:func:`merge_shards`), at the end and, after an interrupted run, at the start of the next.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson

from ccot.dataset import read_manifest
from ccot.jsonl import naming_file, read_json_file

STAMP_SUFFIX = ".stamp.json"


@dataclass
class GenerationsFile:
    """What a generations file holds."""

    texts: dict[str, str] = field(default_factory=dict)
    lines: dict[str, int] = field(default_factory=dict)  # id -> 1-based line number
    unterminated_row: bool = False  # the last line had no newline but was a complete row (parsed)
    interrupted_tail: bool = False  # the last line was cut mid-write (ignored; cut off before appending)
    errors: dict[str, str] = field(default_factory=dict)  # id -> "file:line: why its row cannot be read"


class TooDeepRow(ValueError):
    """A generations row nested deeper than the JSON parser follows; ``row_id`` is its id when the line shows one."""

    def __init__(self, message: str, row_id: str | None):
        super().__init__(message)
        self.row_id = row_id


_ID_FIELD = re.compile(rb'"id"\s*:\s*("(?:[^"\\]|\\.)*"|-?\d+)')


def _decode_row(raw: bytes, where: str) -> dict[str, Any]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{where}: not UTF-8 ({err.reason} at byte {err.start})") from None
    try:
        row = json.loads(text)
    except RecursionError:
        found = _ID_FIELD.search(raw)
        row_id = str(json.loads(found.group(1))) if found else None
        raise TooDeepRow(f"{where}: JSON nested deeper than the parser follows (about {_depth_limit()} levels); "
                         "expected {\"id\": ..., \"text\": \"...\"}", row_id) from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{where}: not a JSON object ({err}); expected {{\"id\": ..., \"text\": ...}}") from None
    if not isinstance(row, dict) or "id" not in row or "text" not in row:
        raise ValueError(f"{where}: expected an object with \"id\" and \"text\", got {text[:80]!r}")
    return row


def _depth_limit() -> int:
    import sys

    return sys.getrecursionlimit()


def read_generations_file(path: str | Path) -> GenerationsFile:
    """Every row of a generations file (an absent file holds none); see the module docstring.

    Raises:
        ValueError: a malformed complete line, or an id that appears twice (both lines named).
    """
    out = GenerationsFile()
    p = Path(path)
    if not p.is_file():
        return out
    data = p.read_bytes()
    cut = data.rfind(b"\n") + 1
    lines = data[:cut].split(b"\n")[:-1]
    tail = data[cut:]
    entries: list[tuple[int, dict[str, Any] | TooDeepRow]] = []

    def decode(raw: bytes, lineno: int) -> dict[str, Any] | TooDeepRow:
        try:
            return _decode_row(raw, f"{p}:{lineno}")
        except TooDeepRow as err:
            if err.row_id is None:
                raise ValueError(f"{err}; no \"id\" can be read from the line") from None
            return err

    for lineno, raw in enumerate(lines, start=1):
        if raw.strip():
            entries.append((lineno, decode(raw, lineno)))
    if tail.strip():
        try:
            entries.append((len(lines) + 1, decode(tail, len(lines) + 1)))
            out.unterminated_row = True
        except ValueError:
            out.interrupted_tail = True  # an interrupted write: ignored, cut off by the next append
    for lineno, row in entries:
        gid = row.row_id if isinstance(row, TooDeepRow) else str(row["id"])
        if gid in out.lines:
            raise ValueError(f"{p}:{lineno}: duplicate id {gid!r} (first at line {out.lines[gid]}); a generations file "
                             "holds one answer per record")
        out.lines[gid] = lineno
        if isinstance(row, TooDeepRow):
            out.errors[str(gid)] = str(row)
        else:
            out.texts[gid] = row["text"]
    return out


def read_generations(path: str | Path) -> dict[str, str]:
    """``{id: text}`` of a generations JSONL file (see :func:`read_generations_file`), to resume into.

    Raises:
        ValueError: as :func:`read_generations_file`, and for a row that cannot be read (nested too
            deep): resuming would append a second row for its id.
    """
    gfile = read_generations_file(path)
    if gfile.errors:
        first = next(iter(gfile.errors.values()))
        raise ValueError(f"{first} ({len(gfile.errors)} such rows); remove them (or use another out_dir) before "
                         "generating into this file")
    return gfile.texts


def append_generations(path: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Append ``{"id", "text"}`` rows and flush, so that an interrupted run loses at most a batch.

    A last line without its newline is completed when it is a whole row and cut off at the last
    newline byte when it is an interrupted write (also inside a UTF-8 character), so the new rows
    start on a line of their own.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.is_file() and p.stat().st_size:
        data = p.read_bytes()
        if not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            try:
                _decode_row(data[cut:], str(p))
                with p.open("ab") as f:
                    f.write(b"\n")
            except ValueError:
                with p.open("r+b") as f:
                    f.truncate(cut)
    with naming_file(p), p.open("ab") as f:
        for row in rows:
            f.write(orjson.dumps({"id": row["id"], "text": row["text"]}) + b"\n")
        f.flush()


# ----------------------------------------------------------------------------------------------
# The stamp of a generations file


def _file_digest(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()[:16]


def model_fingerprint(model: str | None, adapter: str | None) -> dict[str, Any]:
    """What identifies the weights: a hub id as written; a local model folder by its config and
    weight files (names and sizes); an adapter folder by the content of its config and weights."""
    out: dict[str, Any] = {"model": model, "adapter": adapter}
    if model and Path(model).is_dir():
        d = Path(model)
        cfg = d / "config.json"
        out["model_config_sha"] = _file_digest(cfg) if cfg.is_file() else None
        out["model_weights"] = sorted((f.name, f.stat().st_size) for f in d.iterdir()
                                      if f.suffix in (".safetensors", ".bin", ".pt"))
    if adapter and Path(adapter).is_dir():
        d = Path(adapter)
        out["adapter_files"] = {f.name: _file_digest(f) for f in sorted(d.iterdir())
                                if f.is_file() and (f.suffix in (".safetensors", ".bin") or f.name == "adapter_config.json")}
    return out


def generation_stamp(*, model: str | None, adapter: str | None, variant: str, settings: Mapping[str, Any],
                     dataset: str | Path | None = None, prompts: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The stamp of a generations file: model/adapter fingerprint, variant and decoding settings, and
    their hash (what a resume must match); beside them the dataset manifest's hash and each
    sample's prompt hash (``prompt_sha``, id -> digest: what decides which answers still hold)."""
    body = {"weights": model_fingerprint(model, adapter), "variant": variant, "settings": dict(settings)}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    stamp = {**body, "hash": hashlib.sha256(blob.encode()).hexdigest()[:16]}
    if dataset is not None:
        stamp["dataset_manifest_sha"] = manifest_digest(dataset)
    if prompts is not None:
        stamp["prompt_sha"] = dict(prompts)
    return stamp


def manifest_digest(dataset: str | Path) -> str | None:
    """sha256 (16 hex digits) of the dataset's ``manifest.json`` (beside a records file given directly), or None."""
    manifest = read_manifest(dataset)
    return None if manifest is None else manifest.sha256_16


def stamp_path(generations: str | Path) -> Path:
    return Path(str(generations) + STAMP_SUFFIX)


def read_stamp(generations: str | Path) -> dict[str, Any] | None:
    p = stamp_path(generations)
    return read_json_file(p, "generations stamp (ccot eval writes it)") if p.is_file() else None


def _as_json(value: Any) -> Any:
    """``value`` as it reads back from a stamp file (tuples are lists, keys strings)."""
    return json.loads(json.dumps(value, default=str))


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """The keys whose values differ between two stamps, compared as JSON (a tuple equals its list)."""
    if not prefix:
        a, b = _as_json(a), _as_json(b)
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in ("hash", "prompt_sha", "dataset_manifest_sha"):
                out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')}: {a!r} -> {b!r}"]


def _rewrite_generations(p: Path, rows: list[tuple[str, str]]) -> None:
    """Replace ``p`` by these (id, text) rows: a temporary file and one rename, so it is never half-written."""
    tmp = p.with_name(p.name + ".tmp")
    with naming_file(tmp), tmp.open("wb") as f:
        for gid, text in rows:
            f.write(orjson.dumps({"id": gid, "text": text}) + b"\n")
    tmp.replace(p)


def claim_generations(path: str | Path, stamp: dict[str, Any]) -> list[str]:
    """Before generating into ``path``: refuse to resume a file another model / variant / setting
    wrote; drop the answers whose prompt changed since they were generated (they are generated
    again); stamp a new (or empty) file.

    Returns:
        The ids whose answers were dropped because their prompt changed (empty when none did).

    Raises:
        ValueError: the file holds rows but no stamp, or a stamp that differs (the differences named).
    """
    p = Path(path)
    texts = read_generations_file(p).texts if p.is_file() else {}
    has_rows = bool(texts)
    old = read_stamp(p)
    if has_rows and old is None:
        raise ValueError(f"{p} holds generations but no {stamp_path(p).name}: it cannot be shown to come from this "
                         "model and settings; use another out_dir, or overwrite=true to regenerate")
    if old is not None and has_rows and old.get("hash") != stamp["hash"]:
        diff = "; ".join(_differences(old, stamp)[:8])
        raise ValueError(f"{p} was generated under another stamp ({diff}); resuming would mix two models' answers. "
                         "Use another out_dir, or overwrite=true to regenerate")
    changed: list[str] = []
    new_prompts = stamp.get("prompt_sha")
    if new_prompts is not None:
        old_prompts = dict((old or {}).get("prompt_sha") or {})
        changed = [i for i in texts if i in new_prompts and old_prompts.get(i) not in (None, new_prompts[i])]
        if changed:  # rewrite without them (a temporary file and one rename: the file is never half-written)
            dropped = set(changed)
            _rewrite_generations(p, [(gid, text) for gid, text in texts.items() if gid not in dropped])
        # answers of ids this run does not ask for keep the hash of the prompt they were generated for
        stamp = {**stamp, "prompt_sha": {**{i: h for i, h in old_prompts.items() if i in texts}, **new_prompts}}
    stamp_path(p).parent.mkdir(parents=True, exist_ok=True)
    stamp_path(p).write_text(json.dumps(stamp, indent=2, default=str) + "\n", encoding="utf-8")
    return changed


def changed_prompts(stamp: Mapping[str, Any] | None, prompts: Mapping[str, str], ids: Iterable[str]) -> list[str]:
    """The ``ids`` whose prompt hash in ``stamp`` differs from ``prompts`` (none when the stamp has no hashes)."""
    stamped = (stamp or {}).get("prompt_sha") or {}
    return [i for i in ids if i in stamped and i in prompts and stamped[i] != prompts[i]]


# ----------------------------------------------------------------------------------------------
# Per-rank shards (``ccot eval`` across processes)


def shard_path(generations: str | Path, rank: int) -> Path:
    """Rank ``rank``'s shard beside ``generations``: ``generations.jsonl`` -> ``generations.rank<R>.jsonl``."""
    p = Path(generations)
    return p.with_name(f"{p.stem}.rank{int(rank)}{p.suffix}")


def shard_paths(generations: str | Path) -> list[Path]:
    """The shards beside ``generations`` (of any rank and world size), in rank order."""
    p = Path(generations)
    pattern = re.compile(rf"^{re.escape(p.stem)}\.rank(\d+){re.escape(p.suffix)}$")
    if not p.parent.is_dir():
        return []
    found = [(int(m.group(1)), q) for q in p.parent.iterdir() if (m := pattern.match(q.name)) and q.is_file()]
    return [q for _, q in sorted(found)]


def merge_shards(generations: str | Path, stamp: dict[str, Any], order: Sequence[str]) -> int:
    """Fold every shard beside ``generations`` into it and remove them: the one file then holds each id once,
    the ids of ``order`` (the dataset's) first and in that order, then any others in their earlier order.

    Each shard is claimed under ``stamp`` first (:func:`claim_generations`: a shard another model or setting
    wrote is refused, an answer to a changed prompt dropped). An id in both keeps the main file's answer (a
    merge cut off after its rename and before the shards' removal leaves such pairs). The file is rewritten
    through a temporary file and one rename, so it is never half-written.

    Returns:
        The answers the shards added.

    Raises:
        ValueError: a shard with rows and no stamp, or with another stamp (its differences named).
    """
    p = Path(generations)
    shards = shard_paths(p)
    for shard in shards:
        claim_generations(shard, stamp)
    texts = dict(read_generations_file(p).texts)
    before = len(texts)
    for shard in shards:
        for gid, text in read_generations_file(shard).texts.items():
            texts.setdefault(gid, text)
    ordered = [i for i in dict.fromkeys(str(o) for o in order) if i in texts]
    placed = set(ordered)
    ordered += [i for i in texts if i not in placed]
    _rewrite_generations(p, [(gid, texts[gid]) for gid in ordered])
    for shard in shards:
        shard.unlink()
        stamp_path(shard).unlink(missing_ok=True)
    return len(texts) - before
