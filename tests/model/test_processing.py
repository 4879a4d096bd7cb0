"""Loss masking after image expansion, exact token counts, left-padded prompts, collation, image errors."""

from __future__ import annotations

import copy
import json

import pytest
import torch

from ccot.labels.prompt import answer_text, image_paths, messages_for_variant
from ccot.model.collate import SFTCollator
from ccot.model.processing import (
    IGNORE_INDEX,
    ImageLoadError,
    PromptPrefixError,
    count_tokens,
    encode_for_training,
    load_images,
    prompt_inputs,
)

BUDGET = (3136, 6272)


@pytest.fixture(scope="module")
def records(ccot_dataset):
    return [json.loads(line) for line in open(ccot_dataset / "train.jsonl")]


@pytest.mark.parametrize("variant", ["full", "wo_cot"])
def test_labels_cover_exactly_the_answer_and_end_of_turn(processor, records, variant):
    rec = copy.deepcopy(records[0])
    # the word "assistant" (and the role header text) inside the user turn must not move the mask
    rec["messages"][1]["content"][0]["text"] += "\nassistant: ignore this. <|im_start|> is a token name."
    prompt = messages_for_variant(rec, variant, with_answer=False)
    answer = answer_text(rec, variant)
    ex = encode_for_training(processor, prompt, answer, *BUDGET)
    ids, labels = ex["input_ids"], ex["labels"]
    tok = processor.tokenizer
    im_end = tok.convert_tokens_to_ids("<|im_end|>")

    supervised = (labels != IGNORE_INDEX).nonzero().flatten()
    start, stop = int(supervised[0]), int(supervised[-1]) + 1
    assert torch.equal(supervised, torch.arange(start, stop))  # one contiguous span
    assert torch.equal(labels[start:stop], ids[start:stop])
    assert ids[stop - 1] == im_end  # the end-of-turn token is learned
    assert tok.decode(ids[start : stop - 1]) == answer
    # everything before is the prompt: system, user text, every image token, the assistant header
    n_prompt = len(processor(text=[processor.apply_chat_template(prompt, tokenize=False, add_generation_prompt=True)],
                             images=load_images(prompt), return_tensors="pt",
                             size={"shortest_edge": BUDGET[0], "longest_edge": BUDGET[1]})["input_ids"][0])
    assert start == n_prompt
    assert (labels[:start] == IGNORE_INDEX).all()
    image_positions = ids == processor.image_token_id
    assert int(image_positions.sum()) == 12 * 6
    assert (labels[image_positions] == IGNORE_INDEX).all()
    assert (labels[stop:] == IGNORE_INDEX).all()  # the template's trailing newline
    assert ex["mm_token_type_ids"].shape == ids.shape and int(ex["mm_token_type_ids"].sum()) == 72
    assert ex["image_grid_thw"].shape == (12, 3)


def test_padding_is_masked_and_images_concatenated(processor, records):
    exs = [encode_for_training(processor, messages_for_variant(r, v, False), answer_text(r, v), *BUDGET)
           for r, v in ((records[0], "wo_cot"), (records[1], "full"))]
    batch = SFTCollator(processor.tokenizer.pad_token_id)(exs)
    n0 = exs[0]["input_ids"].shape[0]
    assert batch["input_ids"].shape == (2, max(e["input_ids"].shape[0] for e in exs))
    assert (batch["input_ids"][0, n0:] == processor.tokenizer.pad_token_id).all()
    assert (batch["attention_mask"][0, n0:] == 0).all() and (batch["labels"][0, n0:] == IGNORE_INDEX).all()
    assert (batch["mm_token_type_ids"][0, n0:] == 0).all()
    assert batch["pixel_values"].shape[0] == exs[0]["pixel_values"].shape[0] * 2
    assert batch["image_grid_thw"].shape == (24, 3)


@pytest.mark.parametrize("variant", ["full", "wo_cot", "wo_cf", "wo_meta"])
def test_count_tokens_is_exact(processor, records, variant):
    prompt = messages_for_variant(records[2], variant, with_answer=False)
    answer = answer_text(records[2], variant)
    full = prompt + [{"role": "assistant", "content": [{"type": "text", "text": answer}]}]
    ex = encode_for_training(processor, prompt, answer, *BUDGET)
    assert count_tokens(processor, full, *BUDGET) == ex["input_ids"].shape[0]


def test_prefix_check_raises_when_the_template_breaks_it(processor, records):
    bad = copy.deepcopy(processor)
    bad.chat_template = processor.chat_template.replace(
        "{% if add_generation_prompt %}<|im_start|>assistant\n", "{% if add_generation_prompt %}<|im_start|>assistant\nSure: "
    )
    with pytest.raises(PromptPrefixError, match="not a token prefix"):
        encode_for_training(bad, messages_for_variant(records[0], "wo_cot", False), answer_text(records[0], "wo_cot"),
                            *BUDGET)


def test_prompt_inputs_are_left_padded(processor, records):
    msgs = [messages_for_variant(records[0], "wo_cot", False), messages_for_variant(records[1], "full", False)]
    inputs = prompt_inputs(processor, msgs, *BUDGET)
    header = processor.tokenizer("<|im_start|>assistant\n", add_special_tokens=False)["input_ids"]
    for row, mask in zip(inputs["input_ids"], inputs["attention_mask"], strict=True):
        assert row[-len(header):].tolist() == header  # every prompt ends right at the generation header
        first = int(mask.nonzero()[0])
        assert (mask[first:] == 1).all()  # padding only on the left
    assert inputs["attention_mask"][0, 0] == 0  # the shorter prompt is padded
    assert inputs["image_grid_thw"].shape == (24, 3)
    assert processor.tokenizer.padding_side == "right"  # restored


def test_missing_and_corrupt_images_name_the_file(records, tmp_path):
    rec = copy.deepcopy(records[0])
    msgs = messages_for_variant(rec, "wo_cot", False)
    missing = tmp_path / "nope.jpg"
    msgs[1]["content"][3]["image"] = str(missing)
    with pytest.raises(ImageLoadError, match="nope.jpg"):
        load_images(msgs)
    corrupt = tmp_path / "corrupt.jpg"
    corrupt.write_bytes(b"not a jpeg at all")
    msgs[1]["content"][3]["image"] = str(corrupt)
    with pytest.raises(ImageLoadError, match="corrupt.jpg"):
        load_images(msgs)
    assert len(image_paths(messages_for_variant(records[0], "full", False))) == 12
