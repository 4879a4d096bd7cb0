"""Prompt templates and the chat message format, below every stage that uses them.

The labeller fills the templates (:mod:`ccot.labels.prompt`), the model side tokenizes the
messages and trains its tiny tokenizer on the templates (:mod:`ccot.model`); both read them
here, so ``model`` never imports ``labels``. Templates are ``prompts/<name>.txt``, filled with
``str.format``; messages are Qwen chat messages (``{"role", "content": [items]}``, an image item
``{"type": "image", "image": path}``).
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from typing import Any

Message = dict[str, Any]
TEMPLATE_NAMES = ("system", "user", "task_full", "task_wo_cot", "task_wo_cf", "task_wo_meta")


@cache
def load_template(name: str) -> str:
    """The text of ``prompts/<name>.txt`` (shipped inside the package).

    Raises:
        FileNotFoundError: no such template.
    """
    path = resources.files("ccot.prompts").joinpath(f"{name}.txt")
    if not path.is_file():
        raise FileNotFoundError(f"prompt template {name!r} not found at {path} (have {TEMPLATE_NAMES})")
    return path.read_text(encoding="utf-8").strip()


def image_paths(messages: list[Message]) -> list[str]:
    """Image paths of a message list, in order."""
    return [item["image"] for m in messages for item in m["content"] if item.get("type") == "image"]
