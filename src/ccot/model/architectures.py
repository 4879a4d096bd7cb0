"""Qwen2.5-VL architectures from their published hyper-parameters, without any download.

Used by ``scripts/bench_train.py --config 7b --random-init`` to measure the paper setting's
throughput and memory on a randomly initialised model of the real architecture. The values are
those of the public ``config.json`` of ``Qwen/Qwen2.5-VL-{3B,7B}-Instruct``.
"""

from __future__ import annotations

from typing import Any

# Token ids of the Qwen2.5 tokenizer (151643 = <|endoftext|>, its added tokens follow in order).
_TOKEN_IDS = {
    "bos_token_id": 151643,
    "eos_token_id": 151645,
    "image_token_id": 151655,
    "video_token_id": 151656,
    "vision_start_token_id": 151652,
    "vision_end_token_id": 151653,
}

_VISION = {
    "depth": 32,
    "hidden_size": 1280,
    "intermediate_size": 3420,
    "num_heads": 16,
    "in_channels": 3,
    "patch_size": 14,
    "spatial_merge_size": 2,
    "temporal_patch_size": 2,
    "window_size": 112,
    "fullatt_block_indexes": [7, 15, 23, 31],
    "tokens_per_second": 2,
    "hidden_act": "silu",
}

QWEN2_5_VL: dict[str, dict[str, Any]] = {
    "7b": {
        "text": {"vocab_size": 152064, "hidden_size": 3584, "intermediate_size": 18944, "num_hidden_layers": 28,
                 "num_attention_heads": 28, "num_key_value_heads": 4},
        "tie_word_embeddings": False,
        "params": 8.29e9,  # published parameter count
    },
    "3b": {
        "text": {"vocab_size": 151936, "hidden_size": 2048, "intermediate_size": 11008, "num_hidden_layers": 36,
                 "num_attention_heads": 16, "num_key_value_heads": 2},
        "tie_word_embeddings": True,
        "params": 3.75e9,
    },
}


def qwen2_5_vl_config(size: str = "7b"):
    """A ``Qwen2_5_VLConfig`` of the published ``size`` (``"7b"`` or ``"3b"``).

    Raises:
        ValueError: unknown size.
    """
    from transformers import Qwen2_5_VLConfig

    if size not in QWEN2_5_VL:
        raise ValueError(f"unknown Qwen2.5-VL size {size!r}; expected one of {sorted(QWEN2_5_VL)}")
    spec = QWEN2_5_VL[size]
    text = {
        **spec["text"],
        "max_position_embeddings": 128000,
        "rms_norm_eps": 1e-6,
        "hidden_act": "silu",
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e6, "mrope_section": [16, 24, 24]},
        "use_sliding_window": False,
        "bos_token_id": _TOKEN_IDS["bos_token_id"],
        "eos_token_id": _TOKEN_IDS["eos_token_id"],
    }
    vision = {**_VISION, "out_hidden_size": spec["text"]["hidden_size"]}
    return Qwen2_5_VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=_TOKEN_IDS["image_token_id"],
        video_token_id=_TOKEN_IDS["video_token_id"],
        vision_start_token_id=_TOKEN_IDS["vision_start_token_id"],
        vision_end_token_id=_TOKEN_IDS["vision_end_token_id"],
        tie_word_embeddings=spec["tie_word_embeddings"],
    )
