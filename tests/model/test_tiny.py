"""The tiny offline Qwen2.5-VL: tokenizer, processor, chat template, model, all loadable offline."""

from __future__ import annotations

import pytest
from PIL import Image

from ccot.model.tiny import QWEN2_5_VL_CHAT_TEMPLATE, SPECIAL_TOKENS, ensure_tiny_model, make_tiny_model


def test_loads_with_auto_classes(tiny_model):
    from transformers import AutoModelForImageTextToText, AutoProcessor, Qwen2_5_VLProcessor, Qwen2Tokenizer

    processor = AutoProcessor.from_pretrained(tiny_model)
    model = AutoModelForImageTextToText.from_pretrained(tiny_model)
    assert isinstance(processor, Qwen2_5_VLProcessor)
    assert isinstance(processor.tokenizer, Qwen2Tokenizer)
    assert type(processor.image_processor).__name__ == "Qwen2VLImageProcessor"
    assert type(processor.video_processor).__name__ == "Qwen2VLVideoProcessor"
    assert type(model).__name__ == "Qwen2_5_VLForConditionalGeneration"
    assert sum(p.numel() for p in model.parameters()) < 1_000_000
    tok = processor.tokenizer
    assert tok.eos_token == "<|im_end|>" and tok.pad_token == "<|endoftext|>"
    ids = tok.convert_tokens_to_ids(list(SPECIAL_TOKENS))
    assert ids == list(range(ids[0], ids[0] + len(ids)))  # Qwen's order, consecutive
    # token ids of the model config come from the tokenizer
    cfg = model.config
    assert cfg.image_token_id == tok.convert_tokens_to_ids("<|image_pad|>")
    assert cfg.video_token_id == tok.convert_tokens_to_ids("<|video_pad|>")
    assert cfg.vision_start_token_id == tok.convert_tokens_to_ids("<|vision_start|>")
    assert cfg.text_config.eos_token_id == tok.eos_token_id
    assert cfg.text_config.vocab_size == len(tok)
    assert cfg.vision_config.out_hidden_size == cfg.text_config.hidden_size
    assert cfg.text_config.rope_parameters["mrope_section"] == [2, 3, 3]


def test_tokenizer_round_trips_ccot_json_compactly(processor):
    tok = processor.tokenizer
    s = '{"risk_estimation":{"level":"Unsafe","min_ttc_s":1.25},"action_planning":{"meta_action":{"short":"dec","long":"main"}}}'
    ids = tok(s, add_special_tokens=False)["input_ids"]
    assert tok.decode(ids) == s
    assert len(ids) < len(s) / 2.5  # keys and values are merged tokens, digits stay single


def test_chat_template_is_qwen2_5_vl(processor):
    msgs = [
        {"role": "user", "content": [{"type": "image", "image": "a.jpg"}, {"type": "text", "text": "Hi"}]},
        {"role": "assistant", "content": [{"type": "text", "text": "Yo"}]},
    ]
    text = processor.apply_chat_template(msgs, tokenize=False)
    assert text == (
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n"
        "<|im_start|>user\n<|vision_start|><|image_pad|><|vision_end|>Hi<|im_end|>\n"
        "<|im_start|>assistant\nYo<|im_end|>\n"
    )
    gen = processor.apply_chat_template(msgs[:1], tokenize=False, add_generation_prompt=True)
    assert gen.endswith("<|im_end|>\n<|im_start|>assistant\n")
    assert processor.chat_template == QWEN2_5_VL_CHAT_TEMPLATE


@pytest.mark.parametrize("size", [(160, 90), (320, 180)])
def test_camera_image_is_a_handful_of_tokens(processor, size):
    from ccot.model.processing import image_token_count

    out = processor(text=["<|vision_start|><|image_pad|><|vision_end|>"], images=[Image.new("RGB", size)],
                    return_tensors="pt")
    n = int((out["input_ids"] == processor.image_token_id).sum())
    assert n == 6 == image_token_count(processor, size[1], size[0], 3136, 6272)


def test_refuses_non_empty_dir_and_ensure_reuses(tiny_model, tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file").write_text("keep")
    with pytest.raises(FileExistsError, match="overwrite=true"):
        make_tiny_model(tmp_path / "x")
    assert ensure_tiny_model(tiny_model) == tiny_model  # existing model: nothing rebuilt


def test_cli_builds_tiny_model(tmp_path):
    from ccot.cli import main

    assert main(["make-tiny-model", f"out_dir={tmp_path / 'm'}"]) == 0
    assert (tmp_path / "m" / "config.json").is_file() and (tmp_path / "m" / "model.safetensors").is_file()
