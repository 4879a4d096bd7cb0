"""End-to-end on CPU: ``ccot train`` overfits 4 records, greedy decoding reproduces them, merge, resume."""

from __future__ import annotations

import json

import pytest
import torch

from ccot.config import compose
from ccot.jsonl import read_records
from ccot.labels.prompt import answer_text, messages_for_variant
from ccot.labels.schema import VARIANT_MODELS
from ccot.train.recipe import run

VARIANT = "wo_cot"  # a real variant with a short answer (meta-action + 6 waypoints), for speed
BUDGET = (3136, 6272)


def _train(ccot_dataset, tiny_model, out_dir, *overrides):
    cfg = compose("train", [f"data.dataset={ccot_dataset}", f"out_dir={out_dir}", f"model.path={tiny_model}",
                            "train=tiny", f"data.variant={VARIANT}", *overrides])
    assert run(cfg) == 0
    return [json.loads(line) for line in open(out_dir / "train_log.jsonl")]


def _generate(model, processor, records):
    from ccot.model.processing import prompt_inputs

    inputs = prompt_inputs(processor, [messages_for_variant(r, VARIANT, with_answer=False) for r in records], *BUDGET)
    with torch.no_grad():
        out = model.generate(**inputs, max_new_tokens=120, do_sample=False)
    return processor.batch_decode(out[:, inputs["input_ids"].shape[1]:], skip_special_tokens=True)


@pytest.fixture(scope="module")
def overfit_run(ccot_dataset, tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("overfit") / "run"
    log = _train(ccot_dataset, tiny_model, out, "lora=tiny", "train.max_steps=100", "train.per_device_batch_size=4",
                 "train.lr=1e-2", "train.lr_scheduler=constant", "train.save_steps=1000", "train.eval_every_steps=50")
    return out, log


def test_overfit_then_greedy_decoding_reproduces_targets(overfit_run, ccot_dataset):
    from ccot.model.loading import load_for_inference

    out, log = overfit_run
    losses = [row["loss"] for row in log if "loss" in row]
    assert losses[0] > 1.0 and losses[-1] < 0.1, losses[::10]
    records = read_records(ccot_dataset / "train.jsonl")
    model, processor = load_for_inference(None, adapter_dir=out, dtype="float32", device="cpu")
    texts = _generate(model, processor, records)
    for rec, text in zip(records, texts, strict=True):
        assert text == answer_text(rec, VARIANT)
        VARIANT_MODELS[VARIANT].model_validate_json(text)  # parses as the variant's schema


def test_outputs_and_log(overfit_run):
    out, log = overfit_run
    for name in ("adapter_model.safetensors", "adapter_config.json", "config.yaml", "preflight.json",
                 "train_log.jsonl", "tokenizer.json", "chat_template.jinja"):
        assert (out / name).is_file(), name
    steps = [row for row in log if "loss" in row]
    assert [r["step"] for r in steps] == list(range(1, 101))
    assert {"lr", "samples_per_s", "tokens_per_s"} <= set(steps[-1])
    assert log[-1]["final"] is True and log[-1]["samples"] == 4
    adapter = json.loads((out / "adapter_config.json").read_text())
    assert adapter["r"] == 8 and adapter["lora_dropout"] == 0.0
    assert sorted(adapter["modules_to_save"]) == ["embed_tokens", "lm_head"]  # lora=tiny
    assert [r["step"] for r in log if "val_loss" in r] == [0, 50, 100] and (out / "loss.png").is_file()
    pre = json.loads((out / "preflight.json").read_text())
    assert pre["kept"] == 4 and pre["variant"] == VARIANT


def test_merge_gives_the_same_generations(overfit_run, ccot_dataset, tmp_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from ccot.cli import main

    out, _ = overfit_run
    merged = tmp_path / "merged"
    assert main(["merge", f"adapter={out}", f"out_dir={merged}", "dtype=float32"]) == 0
    assert (merged / "model.safetensors").is_file() and not (merged / "adapter_config.json").exists()
    model = AutoModelForImageTextToText.from_pretrained(merged, dtype=torch.float32).eval()
    processor = AutoProcessor.from_pretrained(merged)
    records = read_records(ccot_dataset / "train.jsonl")
    assert _generate(model, processor, records) == [answer_text(r, VARIANT) for r in records]


def test_resume_matches_uninterrupted_run(ccot_dataset, tiny_model, tmp_path, capsys):
    """Stopped at step 5 with a truncated optimizer.pt in its last checkpoint, resumed: same losses, log once per step."""
    # batch 2 over 4 records: 2 steps per epoch, so the resume crosses epoch boundaries; dropout on
    args = ("train.max_steps=6", "train.save_steps=2", "lora.dropout=0.05", "train.eval_every_steps=2")
    full = _train(ccot_dataset, tiny_model, tmp_path / "full", *args)
    part_dir = tmp_path / "part"
    part = _train(ccot_dataset, tiny_model, part_dir, *args, "train.debug_stop_after_steps=5")
    assert {p.name for p in part_dir.glob("checkpoint-*")} == {"checkpoint-2", "checkpoint-4", "checkpoint-5"}
    assert not (part_dir / "adapter_model.safetensors").exists()
    assert max(r["step"] for r in part if "loss" in r) == 5
    with pytest.raises(ValueError, match="not empty; pass resume=true"):
        _train(ccot_dataset, tiny_model, part_dir, *args)
    # a crash while writing the last checkpoint: its optimizer state is cut short
    opt = part_dir / "checkpoint-5" / "optimizer.pt"
    opt.write_bytes(opt.read_bytes()[: opt.stat().st_size // 3])
    with pytest.warns(UserWarning, match=r"checkpoint-5 is unreadable \(optimizer.pt: .*previous checkpoint checkpoint-4"):
        resumed = _train(ccot_dataset, tiny_model, part_dir, *args, "resume=true")
    assert "log rows after step 4 removed" in capsys.readouterr().out
    train_steps = [r["step"] for r in resumed if "loss" in r]
    assert train_steps == list(range(1, 7))  # each step once, though step 5 was trained twice
    val_steps = [r["step"] for r in resumed if "val_loss" in r]
    assert val_steps == sorted(set(val_steps)) == [0, 2, 4, 6]  # the resumed run's start evaluation is not repeated
    assert sum(1 for r in resumed if r.get("final")) == 1
    loss_full = {r["step"]: r["loss"] for r in full if "loss" in r}
    loss_resumed = {r["step"]: r["loss"] for r in resumed if "loss" in r}
    for step in range(1, 7):
        assert loss_resumed[step] == pytest.approx(loss_full[step], rel=1e-4, abs=1e-5), step
    val_full = {r["step"]: r["val_loss"] for r in full if "val_loss" in r}
    for r in resumed:
        if "val_loss" in r:
            assert r["val_loss"] == pytest.approx(val_full[r["step"]], rel=1e-4), r

    from safetensors.torch import load_file

    a = load_file(tmp_path / "full" / "adapter_model.safetensors")
    b = load_file(part_dir / "adapter_model.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)

    # resuming the finished run says so and changes nothing
    log_before = (part_dir / "train_log.jsonl").read_text()
    adapter_mtime = (part_dir / "adapter_model.safetensors").stat().st_mtime_ns
    again = _train(ccot_dataset, tiny_model, part_dir, *args, "resume=true")
    assert "already finished at step 6" in capsys.readouterr().out
    assert (part_dir / "train_log.jsonl").read_text() == log_before and len(again) == len(resumed)
    assert (part_dir / "adapter_model.safetensors").stat().st_mtime_ns == adapter_mtime
    assert (part_dir / "loss.png").is_file()


def test_resume_with_no_readable_checkpoint_is_refused(ccot_dataset, tiny_model, tmp_path):
    from ccot.config import ConfigError
    from ccot.train.recipe import validate

    overrides = [f"data.dataset={ccot_dataset}", f"out_dir={tmp_path / 'run'}", f"model.path={tiny_model}", "train=tiny",
                 f"data.variant={VARIANT}", "train.max_steps=4", "train.save_steps=2", "train.debug_stop_after_steps=2"]
    from ccot.train.recipe import run as train_run

    assert train_run(compose("train", overrides)) == 0
    state = tmp_path / "run" / "checkpoint-2" / "trainer_state.json"
    state.write_text(state.read_text()[:40])
    with pytest.raises(ConfigError, match=r"no checkpoint .* is readable \(checkpoint-2: trainer_state.json"):
        validate(compose("train", [*overrides, "resume=true"]))


@pytest.mark.slow
def test_two_process_ddp_run_via_module_entry_point(ccot_dataset, tiny_model, tmp_path):
    """``torchrun -m ccot.cli train`` (gloo on CPU): 2 ranks, one set of outputs, global batch = 2 x per-rank."""
    import os
    import socket
    import subprocess
    import sys

    with socket.socket() as sock:  # a free port for the rendezvous
        sock.bind(("127.0.0.1", 0))
        port = str(sock.getsockname()[1])
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", port,
           "-m", "ccot.cli", "train", "train=tiny", f"model.path={tiny_model}", f"data.dataset={ccot_dataset}",
           f"data.variant={VARIANT}", f"out_dir={out}", "train.max_steps=2", "train.save_steps=2"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "on 2 process(es)" in proc.stdout and proc.stdout.count("adapter and processor saved") == 1
    log = [json.loads(line) for line in open(out / "train_log.jsonl")]
    steps = [r for r in log if "loss" in r]
    assert [r["step"] for r in steps] == [1, 2] and steps[0]["epoch"] == 1.0  # 4 records / (2 ranks x 2)
    assert sum(1 for r in log if r.get("final")) == 1
    assert (out / "adapter_model.safetensors").is_file()
