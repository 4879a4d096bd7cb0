"""The tiny offline Qwen2.5-VL: tokenizer, processor, chat template, model, all loadable offline."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from ccot.model.tiny import (
    BUILD_INFO_FILE,
    QWEN2_5_VL_CHAT_TEMPLATE,
    SPECIAL_TOKENS,
    build_info,
    make_tiny_model,
)


def test_loads_with_auto_classes(tiny_model):
    from transformers import AutoModelForImageTextToText, AutoProcessor, Qwen2_5_VLProcessor

    processor = AutoProcessor.from_pretrained(tiny_model)
    model = AutoModelForImageTextToText.from_pretrained(tiny_model)
    assert isinstance(processor, Qwen2_5_VLProcessor)
    assert type(processor.tokenizer).__name__ == "TokenizersBackend"  # tokenizer.json as written (see tiny.py)
    assert type(processor.image_processor).__name__ == "Qwen2VLImageProcessor"
    assert type(processor.video_processor).__name__ == "Qwen2VLVideoProcessor"
    assert type(model).__name__ == "Qwen2_5_VLForConditionalGeneration"
    assert sum(p.numel() for p in model.parameters()) < 1_000_000
    tok = processor.tokenizer
    assert tok.eos_token == "<|im_end|>" and tok.pad_token == "<|endoftext|>"
    ids = tok.convert_tokens_to_ids(list(SPECIAL_TOKENS))
    assert ids == list(range(ids[0], ids[0] + len(ids)))  # Qwen's order, consecutive, after the BPE vocab
    assert ids[0] > 256
    # token ids of the model config come from the tokenizer
    cfg = model.config
    assert cfg.image_token_id == tok.convert_tokens_to_ids("<|image_pad|>")
    assert cfg.video_token_id == tok.convert_tokens_to_ids("<|video_pad|>")
    assert cfg.vision_start_token_id == tok.convert_tokens_to_ids("<|vision_start|>")
    assert cfg.text_config.eos_token_id == tok.eos_token_id
    assert cfg.text_config.vocab_size == len(tok)
    assert cfg.vision_config.out_hidden_size == cfg.text_config.hidden_size
    assert cfg.text_config.rope_parameters["mrope_section"] == [2, 3, 3]
    info = build_info(tiny_model)
    assert info is not None and info["pretrained"] is False and info["vocab_size"] == len(tok)


def test_tokenizer_writes_answers_compactly(processor, ccot_dataset):
    """Values and numbers are whole tokens, the JSON scaffolding between them merges: ~3x fewer tokens than Qwen's regex."""
    from tokenizers import Regex, pre_tokenizers
    from transformers.models.qwen2.tokenization_qwen2 import PRETOKENIZE_REGEX

    from ccot.labels.prompt import answer_text

    tok = processor.tokenizer
    rec = json.loads((ccot_dataset / "train.jsonl").read_text().splitlines()[0])
    answer = answer_text(rec, "full")
    ids = tok(answer, add_special_tokens=False)["input_ids"]
    assert tok.decode(ids) == answer
    qwen_pieces = len(pre_tokenizers.Split(Regex(PRETOKENIZE_REGEX), behavior="isolated").pre_tokenize_str(answer))
    assert len(ids) < qwen_pieces / 2.5  # Qwen's regex: at least one token per piece (each digit one)
    pieces = [tok.decode([i]) for i in ids]
    # each counterfactual leaf (its meta-action names included) is one token, in the schema's order
    leaf_tokens = [p for p in pieces if '"short":' in p and '"outcome":"' in p]
    assert len(leaf_tokens) == 9
    # a number is its integer part and its fraction: -12.34 -> "-12", ".34"
    assert [tok.decode([i]) for i in tok("[-12.34,7.5]", add_special_tokens=False)["input_ids"]][1:3] == ["-12", ".34"]
    # the labeller's words are single tokens (the vocabulary sheet covers them)
    for word in ("wet and cloudy", "going straight", "four-way junction", "Unsafe"):
        assert len(tok(word, add_special_tokens=False)["input_ids"]) == 1, word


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


def test_refuses_non_empty_dir(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file").write_text("keep")
    with pytest.raises(FileExistsError, match="overwrite=true"):
        make_tiny_model(tmp_path / "x", ["some text", "some text"])
    assert (tmp_path / "x" / "file").read_text() == "keep"
    with pytest.raises(ValueError, match="conversations"):
        from ccot.model.tiny import PretrainConfig

        make_tiny_model(tmp_path / "y", ["a b", "a b"], pretrain=PretrainConfig(steps=2))
    assert not (tmp_path / "y").exists()  # nothing half-written


def test_turn_documents_split_prompts_from_answers(processor):
    from ccot.model.tiny import turn_documents

    conv = [{"role": "system", "content": [{"type": "text", "text": "S"}]},
            {"role": "user", "content": [{"type": "text", "text": "U"}]},
            {"role": "assistant", "content": [{"type": "text", "text": "A"}]}]
    docs = turn_documents(processor, [conv, conv, conv[-1:]])
    assert docs == ["<|im_start|>system\nS<|im_end|>\n<|im_start|>user\nU<|im_end|>\n",
                    "<|im_start|>assistant\nA<|im_end|>\n",
                    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n"]
    assert "".join(docs[:2]) == processor.apply_chat_template(conv, tokenize=False)


def test_cli_builds_random_tiny_model(tmp_path):
    from ccot.cli import main

    assert main(["make-tiny-model", f"out_dir={tmp_path / 'm'}"]) == 0
    assert (tmp_path / "m" / "config.json").is_file() and (tmp_path / "m" / "model.safetensors").is_file()
    assert json.loads((tmp_path / "m" / BUILD_INFO_FILE).read_text())["pretrained"] is False
    from ccot.config import ConfigError

    with pytest.raises(ConfigError, match="overwrite='no'"):
        main(["make-tiny-model", f"out_dir={tmp_path / 'n'}", "overwrite=no"])
