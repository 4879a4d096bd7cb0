"""The offline 7B/3B configs reproduce the published parameter counts (meta device, no memory)."""

from __future__ import annotations

import pytest
import torch

from ccot.model.architectures import QWEN2_5_VL, qwen2_5_vl_config


@pytest.mark.parametrize("size", sorted(QWEN2_5_VL))
def test_parameter_count_matches_published(size):
    from transformers import Qwen2_5_VLForConditionalGeneration

    with torch.device("meta"):
        model = Qwen2_5_VLForConditionalGeneration(qwen2_5_vl_config(size))
    n = sum(p.numel() for p in model.parameters())
    assert n == pytest.approx(QWEN2_5_VL[size]["params"], rel=0.005)
    cfg = model.config
    assert cfg.vision_config.out_hidden_size == cfg.text_config.hidden_size
    assert sum(cfg.text_config.rope_parameters["mrope_section"]) * 2 == cfg.text_config.hidden_size // cfg.text_config.num_attention_heads


def test_unknown_size():
    with pytest.raises(ValueError, match="unknown Qwen2.5-VL size"):
        qwen2_5_vl_config("72b")
