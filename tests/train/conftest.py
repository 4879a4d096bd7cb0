"""Fixtures: the tiny offline Qwen2.5-VL and a 4-record dataset, built once per session."""

from __future__ import annotations

import pytest

from tests.fixtures.tiny_model import dataset_dir, tiny_model_dir


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """Path of the tiny Qwen2.5-VL (tokenizer, processor, random weights)."""
    return tiny_model_dir(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def ccot_dataset(tmp_path_factory):
    """A dataset folder with train.jsonl (4 records) and val.jsonl (2), 12 real JPEGs per record."""
    return dataset_dir(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def processor(tiny_model):
    from ccot.model.loading import load_processor

    return load_processor(str(tiny_model), 3136, 6272)
