"""Padding collator for encoded training examples (:func:`ccot.model.processing.encode_for_training`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from ccot.model.processing import IGNORE_INDEX


@dataclass
class SFTCollator:
    """Right-pads a list of examples into a batch for ``Qwen2_5_VLForConditionalGeneration``.

    ``input_ids`` are padded with ``pad_token_id``, ``attention_mask`` and ``mm_token_type_ids``
    with 0, ``labels`` with -100; ``pixel_values`` and ``image_grid_thw`` are concatenated along
    the patch / image axis in sample order (the layout the model expects). Examples carrying
    ``sample_id`` keep it out of the model inputs.

    Args:
        pad_token_id (int): the tokenizer's pad id (``<|endoftext|>`` for Qwen).
    """

    pad_token_id: int

    def __call__(self, examples: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
        n = max(int(ex["input_ids"].shape[0]) for ex in examples)
        pad_values = {"input_ids": self.pad_token_id, "attention_mask": 0, "labels": IGNORE_INDEX, "mm_token_type_ids": 0}
        batch: dict[str, torch.Tensor] = {}
        for key, value in pad_values.items():
            if key not in examples[0]:
                continue
            rows = []
            for ex in examples:
                t = ex[key]
                rows.append(torch.cat([t, t.new_full((n - t.shape[0],), value)]))
            batch[key] = torch.stack(rows)
        with_images = [ex for ex in examples if "pixel_values" in ex]
        if with_images:
            batch["pixel_values"] = torch.cat([ex["pixel_values"] for ex in with_images])
            batch["image_grid_thw"] = torch.cat([ex["image_grid_thw"] for ex in with_images])
        return batch
