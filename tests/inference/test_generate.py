"""Prompt adaptation per model family, and a generation smoke test on the tiny Qwen2.5-VL."""

from __future__ import annotations

import pytest

from ccot.extras import installed
from ccot.inference.generate import adapt_messages, prompt_messages, vllm_messages
from ccot.labels.prompt import image_paths, messages_for_variant


def test_qwen_family_keeps_the_prompt(by_name):
    rec = by_name["normal_expert"]
    assert prompt_messages(rec, "full", {"name": "qwen"}) == messages_for_variant(rec, "full", with_answer=False)


def test_family_adaptations(by_name):
    rec = by_name["normal_expert"]
    base = messages_for_variant(rec, "wo_cf", with_answer=False)
    fam = {"name": "llava", "system_role": False, "max_images": 3, "extra_instruction": "JSON only."}
    msgs = adapt_messages(base, fam, rec, "wo_cf")
    assert [m["role"] for m in msgs] == ["user"]
    assert image_paths(msgs) == image_paths(base)[-3:]  # the most recent three (time t)
    assert msgs[0]["content"][0]["text"].startswith(base[0]["content"][0]["text"])
    assert msgs[0]["content"][-1]["text"].endswith("JSON only.")
    assert image_paths(base) and len(image_paths(base)) == 12  # input untouched


def test_vllm_messages_use_file_urls(by_name):
    msgs = vllm_messages(messages_for_variant(by_name["normal_expert"], "full", with_answer=False))
    urls = [it["image_url"]["url"] for m in msgs for it in m["content"] if it["type"] == "image_url"]
    assert len(urls) == 12 and all(u.startswith("file:///") for u in urls)


def test_vllm_backend_is_guarded(tmp_path, by_name):
    if installed("vllm"):
        pytest.skip("vLLM installed: the guard is not exercised")
    from ccot.config import ConfigError
    from ccot.inference.generate import generate_vllm

    with pytest.raises(ConfigError, match=r"pip install 'ccot\[vllm\]'"):
        generate_vllm([by_name["normal_expert"]], tmp_path / "g.jsonl", model="x")


@pytest.fixture(scope="module")
def tiny_model_dir(tiny_model):
    return tiny_model


def test_generation_smoke_on_tiny_model(tiny_model_dir, records, tmp_path, monkeypatch):
    from ccot.inference import generate as G
    from ccot.inference.generations import read_generations
    from ccot.scoring.score import score_generations
    from tests.fixtures.scored_records import with_image_files

    recs = with_image_files(records[:2], tmp_path / "img", size=(64, 48))  # real image files for the record's paths
    out = tmp_path / "gen" / "generations.jsonl"
    gens = G.generate_hf(recs, out, model=str(tiny_model_dir), batch_size=2, max_new_tokens=6, device="cpu", dtype="fp32")
    assert set(gens) == {r["id"] for r in recs} and all(isinstance(t, str) for t in gens.values())
    assert read_generations(out) == gens
    # Resume: nothing left to do, so no model is loaded.
    monkeypatch.setattr(G, "load_model", lambda *a, **k: pytest.fail("model loaded on resume"))
    assert G.generate_hf(recs, out, model=str(tiny_model_dir)) == gens
    _, s = score_generations(recs, gens)
    assert s["n"] == 2  # a random model's text is scored, not dropped
    # The generic path (non-Qwen families): the processor's own chat template loads the images.
    monkeypatch.undo()
    fam = {"name": "generic", "system_role": False, "max_images": 3}
    other = G.generate_hf(recs, tmp_path / "generic.jsonl", model=str(tiny_model_dir), family=fam, batch_size=2,
                          max_new_tokens=4, device="cpu", dtype="fp32", loaded=G.load_model(str(tiny_model_dir), device="cpu"))
    assert set(other) == set(gens)
