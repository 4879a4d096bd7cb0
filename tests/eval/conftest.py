"""Fixtures of the evaluation tests: the four hand-made records of fixtures/records.json."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture(scope="session")
def _records_cache() -> list[dict]:
    return json.loads((FIXTURES / "records.json").read_text())


@pytest.fixture
def records(_records_cache) -> list[dict]:
    """Fresh copies of the fixture records (pos_follow, neg_cross, pos_stopped, neg_early)."""
    return copy.deepcopy(_records_cache)


@pytest.fixture
def by_name(records) -> dict[str, dict]:
    return {r["_fixture"]: r for r in records}


@pytest.fixture
def fixtures_dir() -> Path:
    return FIXTURES
