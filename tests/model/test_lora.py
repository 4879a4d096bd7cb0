"""LoRA contract: adapters only on the language model, base weights frozen, config honoured exactly."""

from __future__ import annotations

import json

import pytest
import torch

from ccot.labels.prompt import answer_text, messages_for_variant
from ccot.model.collate import SFTCollator
from ccot.model.lora import apply_lora, language_model_target_regex
from ccot.model.processing import encode_for_training

LORA = {"r": 8, "alpha": 16, "dropout": 0.05, "bias": "none", "train_merger": False, "modules_to_save": [],
        "target_modules": ["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"]}


def _model(tiny_model):
    from ccot.model.loading import load_model

    torch.manual_seed(0)
    return load_model(str(tiny_model), dtype="float32", attn_implementation="sdpa")


def test_regex_selects_language_model_only():
    import re

    rx = language_model_target_regex(["q_proj", "gate_proj"])
    assert re.fullmatch(rx, "model.language_model.layers.1.self_attn.q_proj")
    assert re.fullmatch(rx, "model.language_model.layers.0.mlp.gate_proj")
    assert not re.fullmatch(rx, "model.visual.blocks.0.mlp.gate_proj")
    assert not re.fullmatch(rx, "model.visual.blocks.0.attn.qkv")
    assert not re.fullmatch(rx, "model.language_model.layers.0.self_attn.k_proj")


def test_only_language_model_wrapped(tiny_model):
    model = apply_lora(_model(tiny_model), LORA)
    wrapped = [n for n, m in model.named_modules() if hasattr(m, "lora_A") and len(m.lora_A)]
    assert len(wrapped) == 2 * 7  # 2 layers x 7 linears
    assert all(".language_model." in n for n in wrapped)
    assert not any("visual" in n for n in wrapped)
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n for n in trainable)
    layer = model.base_model.model.model.language_model.layers[0].self_attn.q_proj
    assert layer.lora_dropout["default"].p == pytest.approx(0.05)


def test_dropout_zero_means_zero_and_merger_switch(tiny_model):
    model = apply_lora(_model(tiny_model), {**LORA, "dropout": 0.0, "train_merger": True})
    layer = model.base_model.model.model.language_model.layers[0].mlp.down_proj
    assert isinstance(layer.lora_dropout["default"], torch.nn.Identity)  # 0.0 stays 0.0, never 0.05
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert any("merger" in n and "lora_" not in n for n in trainable)
    assert not any("visual.blocks" in n for n in trainable)
    with pytest.raises(ValueError, match="dropout"):
        apply_lora(_model(tiny_model), {**LORA, "dropout": None})


def test_training_step_changes_adapters_only(tiny_model, ccot_dataset, processor):
    model = apply_lora(_model(tiny_model), LORA)
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    recs = [json.loads(line) for line in open(ccot_dataset / "train.jsonl")][:2]
    batch = SFTCollator(processor.tokenizer.pad_token_id)([
        encode_for_training(processor, messages_for_variant(r, "wo_cot", False), answer_text(r, "wo_cot"), 3136, 6272)
        for r in recs
    ])
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    for _ in range(2):
        loss = model(**batch).loss
        loss.backward()
        opt.step()
        opt.zero_grad()
    changed_lora = unchanged_base = 0
    for n, p in model.named_parameters():
        if "lora_" in n:
            changed_lora += int(not torch.equal(p, before[n]))
        else:
            torch.testing.assert_close(p, before[n], rtol=0, atol=0)
            unchanged_base += 1
    assert unchanged_base > 0
    # lora_B starts at zero and moves on the first step; lora_A moves from the second
    assert changed_lora == sum(1 for n in before if "lora_" in n)


def test_modules_to_save_trains_embeddings_and_output_layer_in_full(tiny_model):
    model = apply_lora(_model(tiny_model), {**LORA, "modules_to_save": ["embed_tokens", "lm_head"]})
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    full = [n for n in trainable if "lora_" not in n]
    assert any("embed_tokens" in n for n in full) and any("lm_head" in n for n in full)
    assert not any("visual" in n for n in trainable)
    with pytest.raises(ValueError, match="modules_to_save"):
        apply_lora(_model(tiny_model), {**LORA, "modules_to_save": ["patch_embed"]})


def test_paper_recipe_keeps_rank_8_on_the_language_model_only():
    from ccot.config import compose

    for exp in ("ccot_full", "wo_cot", "wo_cf", "wo_meta"):
        lora = compose("train", ["data.dataset=/d", "out_dir=/o", f"experiment={exp}"]).lora
        assert lora.r == 8 and list(lora.modules_to_save) == [] and not lora.train_merger
    tiny = compose("train", ["data.dataset=/d", "out_dir=/o", "train=tiny", "lora=tiny"]).lora
    assert tiny.r == 8 and list(tiny.modules_to_save) == ["embed_tokens", "lm_head"]
