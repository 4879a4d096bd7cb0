"""A tiny random Qwen2.5-VL (tokenizer, processor, model), built offline in about a second.

Stage contract: nothing in -> ``out_dir`` with ``config.json``, ``model.safetensors``, the
tokenizer files, ``preprocessor_config.json``/``video_preprocessor_config.json`` and the chat
template, loadable with ``AutoProcessor.from_pretrained`` and
``AutoModelForImageTextToText.from_pretrained`` under ``HF_HUB_OFFLINE=1``.

The architecture is the real one (``Qwen2_5_VLForConditionalGeneration``) at toy size; only the
tokenizer is new: a byte-level BPE trained with ``tokenizers`` on a few KB of text that looks like
ccot's prompts and C-CoT targets (JSON keys, digits, ``Safe``/``Unsafe``, ``acc``/``main``/``dec``),
so sequences stay short. Special tokens follow Qwen2.5-VL's order, appended after the BPE vocab;
every token id in the model config is read from the tokenizer. The chat template is Qwen2.5-VL's.
"""

from __future__ import annotations

import json
import logging
import random
import shutil
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

log = logging.getLogger(__name__)

# Qwen2.5-VL's added tokens, in their usual order (ids follow the BPE vocab here).
SPECIAL_TOKENS: tuple[str, ...] = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|object_ref_start|>",
    "<|object_ref_end|>",
    "<|box_start|>",
    "<|box_end|>",
    "<|quad_start|>",
    "<|quad_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
)
# Also added by Qwen2.5 but not special (they stay visible when decoding).
NON_SPECIAL_ADDED: tuple[str, ...] = (
    "<tool_call>",
    "</tool_call>",
    "<|fim_prefix|>",
    "<|fim_middle|>",
    "<|fim_suffix|>",
    "<|fim_pad|>",
    "<|repo_name|>",
    "<|file_sep|>",
)

# Qwen2.5-VL's chat template (system default, images/videos as vision_start/pad/end, optional
# "Picture N:" ids, generation prompt "<|im_start|>assistant\n").
QWEN2_5_VL_CHAT_TEMPLATE = (
    "{% set image_count = namespace(value=0) %}{% set video_count = namespace(value=0) %}"
    "{% for message in messages %}"
    "{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n"
    "{% endif %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}"
    "{{ message['content'] }}<|im_end|>\n"
    "{% else %}"
    "{% for content in message['content'] %}"
    "{% if content['type'] == 'image' or 'image' in content or 'image_url' in content %}"
    "{% set image_count.value = image_count.value + 1 %}"
    "{% if add_vision_id %}Picture {{ image_count.value }}: {% endif %}"
    "<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'video' or 'video' in content %}"
    "{% set video_count.value = video_count.value + 1 %}"
    "{% if add_vision_id %}Video {{ video_count.value }}: {% endif %}"
    "<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in content %}"
    "{{ content['text'] }}"
    "{% endif %}"
    "{% endfor %}"
    "<|im_end|>\n"
    "{% endif %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

# Image budget of the tiny model: a 160x90 or 320x180 camera JPEG becomes 56x84 pixels, i.e.
# 4x6 patches of 14 px merged 2x2 -> 6 image tokens per image, 72 for a 12-image sample.
TINY_MIN_PIXELS = 56 * 56
TINY_MAX_PIXELS = 2 * 56 * 56


def _corpus(seed: int = 0) -> str:
    """A few KB of text shaped like ccot's prompts and targets, for training the tiny BPE."""
    rng = random.Random(seed)
    parts: list[str] = []
    from ccot.labels.prompt import load_template

    for name in ("system", "user", "task_full", "task_wo_cot", "task_wo_cf", "task_wo_meta"):
        parts.append(load_template(name))  # the real prompt templates
    acts = ("acc", "main", "dec")
    positions = ("front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right")
    for _ in range(6):
        leaves = [
            {
                "short": s,
                "long": lo,
                "outcome": rng.choice(("Safe", "Unsafe")),
                "min_ttc_s": rng.choice((None, round(rng.uniform(0, 3), 2))),
            }
            for s in acts
            for lo in acts
        ]
        target = {
            "scene_description": {
                "weather": rng.choice(("clear", "rain", "cloudy", "fog")),
                "time_of_day": rng.choice(("noon", "sunset", "night")),
                "road_layout": rng.choice(("four-way junction", "three-way junction")),
            },
            "critical_objects": [
                {
                    "id": rng.randint(1, 400),
                    "category": rng.choice(("car", "truck", "van", "motorcycle", "cyclist", "pedestrian")),
                    "position": rng.choice(positions),
                    "distance_m": round(rng.uniform(1, 60), 2),
                    "behavior": rng.choice(("approaching", "crossing", "stopped", "moving away", "turning")),
                }
            ],
            "risk_estimation": {"level": rng.choice(("Safe", "Unsafe")), "min_ttc_s": round(rng.uniform(0, 3), 2)},
            "counterfactual_reasoning": leaves,
            "action_planning": {
                "meta_action": {"short": rng.choice(acts), "long": rng.choice(acts)},
                "trajectory": [[round(rng.uniform(0, 30), 2), round(rng.uniform(-5, 5), 2)] for _ in range(6)],
            },
        }
        parts.append(json.dumps(target, separators=(",", ":")))
        pts = ", ".join(f"[{rng.uniform(-30, 5):.2f}, {rng.uniform(-5, 5):.2f}]" for _ in range(8))
        parts.append(f"Vehicle {rng.randint(1, 400)} (car): [{pts}]")
    parts.append("0123456789 .,:;-+[]{}\"' null true false Safe Unsafe acc main dec t-0.5 s t-1.0 s")
    return "\n".join(parts)


def build_tokenizer(vocab_size: int = 1024, seed: int = 0):
    """Train a byte-level BPE on :func:`_corpus` and wrap it as a ``Qwen2Tokenizer``.

    Args:
        vocab_size (int): target size of the BPE vocab before the special tokens (the corpus may
            yield fewer merges).
        seed (int): seed of the synthetic part of the corpus.

    Returns:
        transformers.Qwen2Tokenizer: eos ``<|im_end|>``, pad ``<|endoftext|>``, the Qwen2.5-VL
        chat template, Qwen2.5-VL's added tokens in their usual order.
    """
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import AddedToken, Qwen2Tokenizer
    from transformers.models.qwen2.tokenization_qwen2 import PRETOKENIZE_REGEX

    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(PRETOKENIZE_REGEX), behavior="isolated", invert=False),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    bpe.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=1,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    bpe.train_from_iterator(_corpus(seed).splitlines(), trainer=trainer)
    state = json.loads(bpe.to_str())["model"]
    vocab: dict[str, int] = state["vocab"]
    merges = [tuple(m.split(" ")) if isinstance(m, str) else tuple(m) for m in state["merges"]]

    tok = Qwen2Tokenizer(
        vocab=vocab,
        merges=merges,
        unk_token=None,
        bos_token=None,
        eos_token="<|endoftext|>",  # set to <|im_end|> below, once the ids are in Qwen's order
        pad_token="<|endoftext|>",
        model_max_length=32768,
        errors="replace",
    )
    # Qwen2.5-VL's order: <|endoftext|> first, then the rest; ids follow the BPE vocab.
    tok.add_tokens([AddedToken(t, special=True, normalized=False) for t in SPECIAL_TOKENS], special_tokens=True)
    tok.add_tokens([AddedToken(t, special=False, normalized=False) for t in NON_SPECIAL_ADDED])
    tok.eos_token = "<|im_end|>"
    tok.chat_template = QWEN2_5_VL_CHAT_TEMPLATE
    ids = tok.convert_tokens_to_ids(list(SPECIAL_TOKENS))
    if ids != sorted(ids) or len(set(ids)) != len(ids):
        raise RuntimeError(f"special tokens did not get consecutive ids in Qwen's order: {ids}")
    return tok


def build_processor(tokenizer, min_pixels: int = TINY_MIN_PIXELS, max_pixels: int = TINY_MAX_PIXELS):
    """``Qwen2_5_VLProcessor`` (image + video processor) around ``tokenizer`` with a small image budget."""
    from transformers import Qwen2_5_VLProcessor, Qwen2VLImageProcessor, Qwen2VLVideoProcessor

    size = {"shortest_edge": int(min_pixels), "longest_edge": int(max_pixels)}
    return Qwen2_5_VLProcessor(
        image_processor=Qwen2VLImageProcessor(size=size),
        tokenizer=tokenizer,
        video_processor=Qwen2VLVideoProcessor(size=size),
        chat_template=QWEN2_5_VL_CHAT_TEMPLATE,
    )


def tiny_config(tokenizer, **text_overrides: Any):
    """A tiny ``Qwen2_5_VLConfig``; token ids are read from ``tokenizer``.

    Text: hidden 64, 2 layers, 4 heads (head dim 16), 2 KV heads, intermediate 128, M-RoPE
    sections [2, 3, 3] (sum = head_dim / 2), ``initializer_range=0.2`` (with 0.02, LoRA-only
    training of a random model stalls). Vision: depth 2, hidden 64, 4 heads, output = text hidden.
    """
    from transformers import Qwen2_5_VLConfig

    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    text = {
        "vocab_size": len(tokenizer),
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "max_position_embeddings": 32768,
        "rms_norm_eps": 1e-6,
        "initializer_range": 0.2,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": [2, 3, 3]},
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
        "pad_token_id": ids["<|endoftext|>"],
    }
    text.update(text_overrides)
    vision = {
        "depth": 2,
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_heads": 4,
        "out_hidden_size": text["hidden_size"],
        "patch_size": 14,
        "spatial_merge_size": 2,
        "temporal_patch_size": 2,
        "window_size": 56,
        "fullatt_block_indexes": [1],
        "tokens_per_second": 2,
    }
    return Qwen2_5_VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=False,
    )


def make_tiny_model(
    out_dir: str | Path,
    *,
    seed: int = 0,
    vocab_size: int = 1024,
    min_pixels: int = TINY_MIN_PIXELS,
    max_pixels: int = TINY_MAX_PIXELS,
    overwrite: bool = False,
) -> Path:
    """Build and save the tiny Qwen2.5-VL (tokenizer, processor, random model) into ``out_dir``.

    Args:
        out_dir (str | Path): destination folder; must be empty or absent unless ``overwrite``.
        seed (int): seeds the tokenizer corpus and the weight initialisation (same seed, same files).
        vocab_size (int): BPE vocab target before special tokens.
        min_pixels (int): image processor ``shortest_edge`` (minimum pixels per image).
        max_pixels (int): image processor ``longest_edge`` (maximum pixels per image).
        overwrite (bool): replace an existing non-empty ``out_dir``.

    Returns:
        Path: ``out_dir``.

    Raises:
        FileExistsError: ``out_dir`` is non-empty and ``overwrite`` is false.
    """
    import torch
    from transformers import Qwen2_5_VLForConditionalGeneration

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} is not empty; pass overwrite=true to replace it")
        shutil.rmtree(out)
    tmp = out.with_name(out.name + f".tmp-{random.randrange(1 << 30):x}")
    tmp.mkdir(parents=True)
    try:
        tokenizer = build_tokenizer(vocab_size=vocab_size, seed=seed)
        processor = build_processor(tokenizer, min_pixels=min_pixels, max_pixels=max_pixels)
        torch.manual_seed(seed)
        model = Qwen2_5_VLForConditionalGeneration(tiny_config(tokenizer))
        model.generation_config.eos_token_id = tokenizer.eos_token_id
        model.generation_config.pad_token_id = tokenizer.pad_token_id
        model.generation_config.bos_token_id = tokenizer.convert_tokens_to_ids("<|endoftext|>")
        model.save_pretrained(tmp)
        processor.save_pretrained(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    # atomic publish, so a concurrent builder (or an interrupted one) never leaves half a model
    if out.exists():
        out.rmdir()
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp.rename(out)
    except OSError:  # another process published first: keep theirs
        shutil.rmtree(tmp, ignore_errors=True)
    n = sum(p.numel() for p in model.parameters())
    log.info("tiny Qwen2.5-VL: %d parameters, vocab %d -> %s", n, len(tokenizer), out)
    return out


def ensure_tiny_model(path: str | Path, **kwargs: Any) -> Path:
    """``path`` if it already holds a model (``config.json``), else build the tiny model there."""
    path = Path(path).expanduser()
    if (path / "config.json").is_file():
        return path
    return make_tiny_model(path, **kwargs)


def run(cfg: DictConfig) -> int:
    """Build a tiny random Qwen2.5-VL offline: ``ccot make-tiny-model out_dir=DIR [overwrite=true]``.

    Writes tokenizer, processor (Qwen2VLImageProcessor + Qwen2VLVideoProcessor, chat template) and a
    ~0.4 M-parameter model that ``ccot train model=tiny model.path=DIR`` and the evaluator load like
    any hub checkpoint.
    """
    out = make_tiny_model(
        cfg.out_dir,
        seed=int(cfg.seed),
        vocab_size=int(cfg.vocab_size),
        min_pixels=int(cfg.min_pixels),
        max_pixels=int(cfg.max_pixels),
        overwrite=bool(cfg.overwrite),
    )
    print(f"tiny Qwen2.5-VL written to {out}")
    return 0
