"""Fixtures of the evaluation tests: real records of a freshly simulated set (fixtures/records.jsonl).

``fixtures/make_records.py`` regenerates them with the current simulator and labeller; each record
is tagged ``_fixture`` with its case (normal_expert, accident_leaf, accident_unsafe, follower,
accident_late).
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest

from ccot.jsonl import read_records

FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture(scope="session")
def _records_cache() -> list[dict]:
    return read_records(FIXTURES / "records.jsonl")


@pytest.fixture
def records(_records_cache) -> list[dict]:
    """Fresh copies of the fixture records."""
    return copy.deepcopy(_records_cache)


@pytest.fixture
def by_name(records) -> dict[str, dict]:
    return {r["_fixture"]: r for r in records}


@pytest.fixture
def fixtures_dir() -> Path:
    return FIXTURES


def with_image_files(records: list[dict], folder: Path, size: tuple[int, int] = (64, 36)) -> list[dict]:
    """Write a real JPEG for every image path of ``records`` under ``folder`` and point the records at them."""
    from PIL import Image

    for rec in records:
        for m in rec["messages"]:
            for it in m["content"]:
                if it.get("type") == "image":
                    p = folder / it["image"]
                    p.parent.mkdir(parents=True, exist_ok=True)
                    Image.new("RGB", size, (120, 130, 140)).save(p)
                    it["image"] = str(p)
    return records


def write_dataset(folder: Path, records: list[dict], train: list[dict] | None = None) -> Path:
    """A ``ccot build``-like folder: val.jsonl, train.jsonl and the fixtures' manifest.json."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "val.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (folder / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in (train if train is not None else records)))
    shutil.copy(FIXTURES / "manifest.json", folder / "manifest.json")
    return folder


@pytest.fixture
def dataset(records, tmp_path) -> Path:
    return write_dataset(tmp_path / "data", records)
