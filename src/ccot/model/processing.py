"""Chat messages -> Qwen2.5-VL processor inputs, shared by training and inference.

Stage contract: a message list in the Qwen chat format (``ccot.prompts``) -> the processor's
tensors. Text always goes through ``processor.apply_chat_template`` (the processor's own template,
the same one inference uses), images through the processor with an explicit pixel budget. Nothing
is ever truncated and no sample is ever replaced by another: a missing or unreadable image raises
:class:`ImageLoadError` naming the file.

- :func:`load_images`: PIL-load the images of a message list, in order.
- :func:`encode_for_training`: one training example with loss labels on the assistant answer only.
- :func:`count_tokens`: exact sequence length of a message list from the image headers (fast).
- :func:`prompt_inputs`: a batch of generation prompts, left-padded, for ``model.generate``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ccot.prompts import image_paths

IGNORE_INDEX = -100
Messages = list[dict[str, Any]]


class ImageLoadError(FileNotFoundError):
    """An image of a sample is missing or cannot be decoded (the message names the file)."""


class PromptPrefixError(ValueError):
    """The prompt-only rendering is not a token prefix of the full rendering."""


def image_kwargs(min_pixels: int | None, max_pixels: int | None) -> dict[str, Any]:
    """Processor kwargs for an image budget; ``{}`` keeps the processor's own ``size``.

    Qwen2.5-VL resizes each image to a multiple of 28 px whose area lies in
    ``[min_pixels, max_pixels]``; one image token covers 28x28 px.
    """
    if min_pixels is None and max_pixels is None:
        return {}
    if min_pixels is None or max_pixels is None:
        raise ValueError(f"set both min_pixels and max_pixels or neither, got {min_pixels=} {max_pixels=}")
    if int(min_pixels) > int(max_pixels):
        raise ValueError(f"min_pixels ({min_pixels}) must not exceed max_pixels ({max_pixels})")
    return {"size": {"shortest_edge": int(min_pixels), "longest_edge": int(max_pixels)}}


@contextlib.contextmanager
def _open_image(path: str, decode: bool = False):
    """``PIL.Image.open`` (and, with ``decode``, the pixel data) with errors that name the file."""
    from PIL import Image

    p = Path(path)
    if not p.is_file():
        raise ImageLoadError(f"image not found: {p}")
    try:
        im = Image.open(p)
        if decode:
            im.load()
    except Exception as exc:  # PIL raises several types for corrupt files
        raise ImageLoadError(f"cannot read image {p}: {exc}") from exc
    with im:
        yield im


def load_images(messages: Messages) -> list:
    """PIL images (RGB) of a message list, in message order.

    Raises:
        ImageLoadError: an image path is missing or cannot be decoded; the message names the file.
    """
    images = []
    for path in image_paths(messages):
        with _open_image(path, decode=True) as im:
            images.append(im.convert("RGB"))
    return images


def verify_image(path: str) -> None:
    """Decode ``path`` completely once (a truncated or corrupt file fails here, not in a training step).

    Raises:
        ImageLoadError: the file is missing or cannot be decoded; the message names it.
    """
    with _open_image(path, decode=True):
        pass


def image_sizes(messages: Messages) -> list[tuple[int, int]]:
    """``(height, width)`` of each image of a message list, from the file headers only.

    Raises:
        ImageLoadError: an image path is missing or its header cannot be read.
    """
    sizes = []
    for path in image_paths(messages):
        with _open_image(path) as im:
            w, h = im.size
        sizes.append((h, w))
    return sizes


def render(processor, messages: Messages, add_generation_prompt: bool = False) -> str:
    """The processor's chat template applied to ``messages`` (text, one ``<|image_pad|>`` per image)."""
    return processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=add_generation_prompt)


def image_token_count(processor, height: int, width: int, min_pixels: int | None, max_pixels: int | None) -> int:
    """Image tokens the processor emits for one ``height`` x ``width`` image under the budget."""
    ip = processor.image_processor
    patches = ip.get_number_of_image_patches(height, width, image_kwargs(min_pixels, max_pixels))
    return patches // (ip.merge_size**2)


def count_tokens(
    processor, messages: Messages, min_pixels: int | None, max_pixels: int | None, *, text: str | None = None
) -> int:
    """Exact token count of ``messages`` after image-token expansion, without decoding any image.

    The chat template text is tokenized once; each ``<|image_pad|>`` placeholder (a single special
    token) is then counted as the number of tokens its image expands to, computed from the image
    header with the processor's own resize rule.

    Args:
        processor: a Qwen2.5-VL processor.
        messages: chat messages (with or without the assistant turn).
        min_pixels, max_pixels: the image budget (``None`` = processor default).
        text: the rendered template, if already computed.
    """
    text = render(processor, messages) if text is None else text
    n_text = len(processor.tokenizer(text, add_special_tokens=False)["input_ids"])
    sizes = image_sizes(messages)
    if text.count(processor.image_token) != len(sizes):
        raise ValueError(
            f"chat template rendered {text.count(processor.image_token)} image placeholders for {len(sizes)} images"
        )
    return n_text - len(sizes) + sum(image_token_count(processor, h, w, min_pixels, max_pixels) for h, w in sizes)


def _process(processor, texts: list[str], images: list | None, min_pixels, max_pixels, **kwargs):
    return processor(
        text=texts,
        images=images or None,
        return_tensors="pt",
        **image_kwargs(min_pixels, max_pixels),
        **kwargs,
    )


def _prompt_ids(processor, prompt_text: str, images: list, full, min_pixels, max_pixels) -> torch.Tensor:
    """Token ids of the prompt rendering after image expansion, as the processor would produce them.

    The images were already processed for the full conversation; the processor's own text path
    (``replace_image_token`` + ``get_text_with_replacements`` + its tokenizer) expands the prompt's
    placeholders from that output instead of resizing every image a second time. Processors
    without that API get a second full processor call.
    """
    if images and hasattr(processor, "get_text_with_replacements") and hasattr(processor, "replace_image_token"):
        grid = {"image_grid_thw": full["image_grid_thw"]}
        replacements = [processor.replace_image_token(grid, image_idx=i) for i in range(len(images))]
        expanded, _ = processor.get_text_with_replacements([prompt_text], replacements)
        ids = processor.tokenizer(expanded, add_special_tokens=False)["input_ids"][0]
        return torch.tensor(ids, dtype=full["input_ids"].dtype)
    return _process(processor, [prompt_text], images, min_pixels, max_pixels)["input_ids"][0]


def encode_for_training(
    processor,
    prompt_messages: Messages,
    answer: str,
    min_pixels: int | None,
    max_pixels: int | None,
    images: list | None = None,
) -> dict[str, torch.Tensor]:
    """One training example: processor tensors plus ``labels`` on the assistant answer only.

    The prompt (``add_generation_prompt=True``) and the full conversation (prompt + assistant turn)
    are both rendered by the processor's chat template and tokenized by the processor with the same
    images, i.e. after image-token expansion (the prompt reuses the full call's image output, see
    :func:`_prompt_ids`). The prompt ids must be a prefix of the full ids; the
    labels are ``-100`` on that prefix (system, user text, image tokens, the assistant header) and
    equal to the input ids on the answer and its end-of-turn token ``<|im_end|>``; whatever the
    template adds after the end-of-turn token (a newline) is masked too.

    Args:
        processor: a Qwen2.5-VL processor.
        prompt_messages: system + user turns (no assistant turn).
        answer: the assistant text.
        min_pixels, max_pixels: image budget.
        images: the PIL images of ``prompt_messages`` if already loaded.

    Returns:
        dict: 1-D ``input_ids``, ``attention_mask``, ``labels``, ``mm_token_type_ids`` (when the
        processor returns it), and ``pixel_values`` / ``image_grid_thw`` when there are images.

    Raises:
        PromptPrefixError: the prompt rendering is not a token prefix of the full rendering, or the
            answer span does not decode back to ``answer``.
        ImageLoadError: an image is missing or unreadable.
    """
    if images is None:
        images = load_images(prompt_messages)
    full_messages = list(prompt_messages) + [{"role": "assistant", "content": [{"type": "text", "text": answer}]}]
    prompt_text = render(processor, prompt_messages, add_generation_prompt=True)
    full_text = render(processor, full_messages)
    full = _process(processor, [full_text], images, min_pixels, max_pixels)
    p_ids = _prompt_ids(processor, prompt_text, images, full, min_pixels, max_pixels)

    ids = full["input_ids"][0]
    n_prompt = p_ids.shape[0]
    if n_prompt >= ids.shape[0] or not torch.equal(ids[:n_prompt], p_ids):
        raise PromptPrefixError(
            "the generation prompt is not a token prefix of the full conversation "
            f"(prompt {n_prompt} tokens, full {ids.shape[0]}); the chat template or tokenizer "
            "merges tokens across the assistant header"
        )
    eos_id = processor.tokenizer.convert_tokens_to_ids("<|im_end|>")
    after = (ids[n_prompt:] == eos_id).nonzero()
    if after.numel() == 0:
        raise PromptPrefixError("no <|im_end|> after the assistant answer in the rendered conversation")
    end = n_prompt + int(after[0]) + 1  # include the end-of-turn token
    decoded = processor.tokenizer.decode(ids[n_prompt : end - 1], skip_special_tokens=False)
    if decoded != answer:
        raise PromptPrefixError(f"the answer span decodes to {decoded[:80]!r}..., expected {answer[:80]!r}...")
    labels = torch.full_like(ids, IGNORE_INDEX)
    labels[n_prompt:end] = ids[n_prompt:end]

    out = {
        "input_ids": ids,
        "attention_mask": full["attention_mask"][0],
        "labels": labels,
    }
    if "mm_token_type_ids" in full:
        out["mm_token_type_ids"] = full["mm_token_type_ids"][0]
    if "pixel_values" in full:
        out["pixel_values"] = full["pixel_values"]
        out["image_grid_thw"] = full["image_grid_thw"]
    return out


def prompt_inputs(
    processor,
    messages_batch: Sequence[Messages],
    min_pixels: int | None,
    max_pixels: int | None,
):
    """Batched, LEFT-padded generation inputs for a list of prompt message lists.

    Each message list is rendered with ``add_generation_prompt=True`` by the processor's chat
    template (any assistant turn is dropped first), its images are loaded with :func:`load_images`
    and the whole batch goes through the processor in one call, padded on the left so that
    ``model.generate(**inputs)`` continues every row right after its own prompt.

    Args:
        processor: a Qwen2.5-VL processor.
        messages_batch: one message list per sample (e.g. ``messages_for_variant(rec, v, with_answer=False)``).
        min_pixels, max_pixels: the image budget (use the one training used).

    Returns:
        transformers.BatchFeature: ``input_ids``, ``attention_mask``, ``mm_token_type_ids``,
        ``pixel_values``, ``image_grid_thw``; move it with ``.to(model.device)``.

    Raises:
        ImageLoadError: an image is missing or unreadable.

    Example:
        >>> inputs = prompt_inputs(processor, [msgs_a, msgs_b], 3136, 6272).to(model.device)
        >>> out = model.generate(**inputs, max_new_tokens=512, do_sample=False)
        >>> texts = processor.batch_decode(out[:, inputs["input_ids"].shape[1]:], skip_special_tokens=True)
    """
    texts, images = [], []
    for messages in messages_batch:
        prompt = [m for m in messages if m["role"] != "assistant"]
        texts.append(render(processor, prompt, add_generation_prompt=True))
        images.extend(load_images(prompt))
    tok = processor.tokenizer
    old_side = tok.padding_side
    tok.padding_side = "left"
    try:
        return _process(processor, texts, images, min_pixels, max_pixels, padding=True, padding_side="left")
    finally:
        tok.padding_side = old_side
