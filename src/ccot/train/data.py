"""DeepAccident-CCoT records -> training examples, with a preflight that never truncates.

Stage contract: ``<dataset>/train.jsonl`` (``docs/records.md``) -> :class:`SFTDataset` of
encoded examples for :class:`ccot.model.collate.SFTCollator`.

:func:`preflight` runs before the model is even loaded: it reads every record, renders the
variant's conversation with the processor's chat template and counts its tokens (text + image
tokens, from the image headers, so every image is also checked to exist and be readable). A
sample over ``max_length`` is never truncated: by default the preflight raises
:class:`OverlongSampleError` naming the sample, its length and the budget; with
``skip_overlong=True`` it is dropped and counted. A missing or unreadable image raises
:class:`ccot.model.processing.ImageLoadError` naming the file; no sample is ever replaced by
another one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ccot.labels.prompt import answer_text, messages_for_variant
from ccot.labels.schema import check_variant
from ccot.model.processing import count_tokens, encode_for_training, render


class OverlongSampleError(ValueError):
    """A sample's token count exceeds ``data.max_length``."""


@dataclass(frozen=True)
class Example:
    """One training example before encoding."""

    id: str
    prompt_messages: list[dict[str, Any]]  # system + user turns of the variant
    answer: str  # the variant's assistant text
    n_tokens: int  # full sequence length after image-token expansion


@dataclass
class PreflightReport:
    """What the preflight kept and skipped, with the length distribution of all samples."""

    examples: list[Example]
    skipped: list[tuple[str, int]] = field(default_factory=list)  # (sample id, tokens)
    lengths: list[int] = field(default_factory=list)  # every sample, kept or not
    max_length: int = 0

    def stats(self) -> dict[str, float]:
        a = np.asarray(self.lengths, dtype=float)
        if a.size == 0:
            return {"n": 0}
        return {
            "n": int(a.size),
            "min": int(a.min()),
            "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)),
            "max": int(a.max()),
            "mean": float(a.mean()),
            "budget": int(self.max_length),
            "skipped": len(self.skipped),
            "kept": len(self.examples),
            "total_tokens_kept": int(sum(e.n_tokens for e in self.examples)),
        }

    def summary(self) -> str:
        s = self.stats()
        if s["n"] == 0:
            return "preflight: no samples"
        line = (
            f"preflight: {s['n']} samples, tokens (text + image) min {s['min']} / median {s['median']:.0f} / "
            f"p95 {s['p95']:.0f} / max {s['max']} (budget data.max_length={s['budget']})"
        )
        if self.skipped:
            worst = max(self.skipped, key=lambda x: x[1])
            line += f"; skipped {len(self.skipped)} over-long samples (longest {worst[0]}: {worst[1]} tokens)"
        return line


def preflight(
    records: list[dict[str, Any]],
    processor,
    variant: str,
    min_pixels: int | None,
    max_pixels: int | None,
    max_length: int,
    skip_overlong: bool = False,
) -> PreflightReport:
    """Token-count every sample and apply the sequence budget (see the module docstring).

    Args:
        records: records in the ``docs/records.md`` format.
        processor: the Qwen2.5-VL processor training will use.
        variant: ``full`` | ``wo_cot`` | ``wo_cf`` | ``wo_meta``.
        min_pixels, max_pixels: the image budget.
        max_length: the sequence budget in tokens (text + image tokens).
        skip_overlong: drop over-budget samples instead of raising.

    Returns:
        PreflightReport: the kept examples, the skipped ``(id, length)`` pairs and all lengths.

    Raises:
        OverlongSampleError: a sample exceeds ``max_length`` and ``skip_overlong`` is false.
        ImageLoadError: an image is missing or unreadable.
    """
    check_variant(variant)
    report = PreflightReport(examples=[], max_length=int(max_length))
    for rec in records:
        sid = str(rec.get("id"))
        prompt = messages_for_variant(rec, variant, with_answer=False)
        answer = answer_text(rec, variant)
        full = prompt + [{"role": "assistant", "content": [{"type": "text", "text": answer}]}]
        n = count_tokens(processor, full, min_pixels, max_pixels, text=render(processor, full))
        report.lengths.append(n)
        if n > max_length:
            if not skip_overlong:
                raise OverlongSampleError(
                    f"sample {sid} is {n} tokens (text + image tokens) but data.max_length is {max_length}; "
                    "samples are never truncated: raise data.max_length, lower data.max_pixels, "
                    "or set data.skip_overlong=true to skip over-long samples"
                )
            report.skipped.append((sid, n))
            continue
        report.examples.append(Example(id=sid, prompt_messages=prompt, answer=answer, n_tokens=n))
    return report


class SFTDataset(torch.utils.data.Dataset):
    """Encodes preflighted examples on access (images decoded in the dataloader workers).

    Args:
        examples: from :func:`preflight`.
        processor: the Qwen2.5-VL processor.
        min_pixels, max_pixels: the image budget (the same as the preflight's).
    """

    def __init__(self, examples: list[Example], processor, min_pixels: int | None, max_pixels: int | None):
        self.examples = examples
        self.processor = processor
        self.min_pixels = min_pixels
        self.max_pixels = max_pixels

    def __len__(self) -> int:
        return len(self.examples)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        ex = self.examples[i]
        item = encode_for_training(self.processor, ex.prompt_messages, ex.answer, self.min_pixels, self.max_pixels)
        if item["input_ids"].shape[0] != ex.n_tokens:  # the preflight's count must be the truth
            raise RuntimeError(
                f"sample {ex.id}: encoded to {item['input_ids'].shape[0]} tokens, preflight counted {ex.n_tokens}"
            )
        return item
