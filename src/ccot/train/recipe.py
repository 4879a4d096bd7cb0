"""LoRA fine-tuning of Qwen2.5-VL on DeepAccident-CCoT records: THE training recipe.

Read top to bottom: :func:`run` validates the config (before anything heavy), resolves the model,
runs the data preflight, loads the model and applies LoRA, then trains with the transformers
``Trainer`` (single process, or multi-GPU / DeepSpeed / FSDP under ``accelerate launch``) and
saves the adapter.

Outputs in ``out_dir``:

- ``adapter_model.safetensors`` + ``adapter_config.json`` (``save_pretrained``) and the processor;
- ``config.yaml``: the resolved config; ``preflight.json``: the length distribution and skips;
- ``train_log.jsonl``: one line per logging step (step, epoch, loss, lr, grad_norm, samples/s,
  tokens/s) and a final summary line;
- ``checkpoint-<step>/`` every ``train.save_steps`` optimizer steps (``resume=true`` continues from
  the last one with the same data order); ``runs/`` TensorBoard logs when tensorboard is installed.

A non-empty ``out_dir`` is refused unless ``resume=true`` (continue) or ``overwrite=true`` (replace a
previous ccot run).
"""

from __future__ import annotations

import importlib.util
import json
import logging
import math
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from ccot.config import config_hash, to_container

log = logging.getLogger(__name__)

# Keys that may change between an interrupted run and its resumption.
_RESUME_FREE_KEYS = {"resume", "overwrite", "train.debug_stop_after_steps", "train.max_steps", "train.epochs",
                     "train.save_steps", "train.logging_steps", "train.dataloader_num_workers"}


class ConfigError(ValueError):
    """The training config cannot run (named key and the fix in the message)."""


# --------------------------------------------------------------------------- validation


def validate(cfg: DictConfig) -> tuple[Path, Path, str | None]:
    """Fail fast, before any model or distributed work: dataset, variant, out_dir policy.

    Returns:
        tuple: ``(dataset_dir, out_dir, last_checkpoint or None)``.

    Raises:
        ConfigError: missing dataset, bad variant, or a non-empty ``out_dir`` without
            ``resume=true`` / ``overwrite=true``.
    """
    from transformers.trainer_utils import get_last_checkpoint

    from ccot.labels.schema import VARIANTS

    if OmegaConf.is_missing(cfg.data, "dataset"):
        raise ConfigError("data.dataset is required: the folder with train.jsonl from `ccot build` (data.dataset=DIR)")
    dataset = Path(str(cfg.data.dataset)).expanduser()
    if not (dataset / "train.jsonl").is_file():
        raise ConfigError(f"data.dataset={dataset} has no train.jsonl (build one with `ccot build ... out_dir={dataset}`)")
    if cfg.data.variant not in VARIANTS:
        raise ConfigError(f"data.variant={cfg.data.variant!r}; expected one of {list(VARIANTS)}")
    if not 0.0 <= float(cfg.train.warmup_ratio) < 1.0:
        raise ConfigError(f"train.warmup_ratio={cfg.train.warmup_ratio} must be in [0, 1) (a fraction of the total steps)")
    if cfg.train.max_steps is None and float(cfg.train.epochs) <= 0:
        raise ConfigError(f"train.epochs={cfg.train.epochs} must be positive (or set train.max_steps)")
    if OmegaConf.is_missing(cfg, "out_dir"):
        raise ConfigError("out_dir is required (out_dir=DIR)")
    out_dir = Path(str(cfg.out_dir)).expanduser()
    if bool(cfg.resume) and bool(cfg.get("overwrite", False)):
        raise ConfigError("resume=true and overwrite=true contradict each other; pick one")
    last = None
    if out_dir.exists() and any(out_dir.iterdir()):
        if bool(cfg.resume):
            last = get_last_checkpoint(str(out_dir))
            _check_resume_config(cfg, out_dir)
        elif bool(cfg.get("overwrite", False)):
            if not (out_dir / "config.yaml").is_file():
                raise ConfigError(f"overwrite=true but {out_dir} does not look like a ccot training run (no config.yaml); "
                                  "remove it yourself or pick another out_dir")
        else:
            raise ConfigError(f"out_dir {out_dir} is not empty; pass resume=true to continue the run there, "
                              "overwrite=true to replace it, or choose another out_dir")
    return dataset, out_dir, last


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _check_resume_config(cfg: DictConfig, out_dir: Path) -> None:
    saved_path = out_dir / "config.yaml"
    if not saved_path.is_file():
        return
    saved = _flat(to_container(OmegaConf.load(saved_path)))
    now = _flat(to_container(cfg))
    diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k) and k not in _RESUME_FREE_KEYS)
    if diff:
        raise ConfigError(
            f"resume=true but the config differs from {saved_path} in {diff}; "
            "resume with the same settings or start a new out_dir"
        )


# --------------------------------------------------------------------------- trainer pieces


def _precision(cfg_train: DictConfig) -> bool:
    """``train.bf16``: ``auto`` = bf16 only where the hardware has it (CUDA with bf16 support)."""
    bf16 = cfg_train.bf16
    if bf16 == "auto":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return bool(bf16)


def _make_trainer_class():
    from transformers import Trainer

    class CCoTTrainer(Trainer):
        """``Trainer`` that also logs samples/s and tokens/s (summed over processes)."""

        def training_step(self, model, inputs, num_items_in_batch=None):
            self._ccot_samples = getattr(self, "_ccot_samples", 0) + int(inputs["input_ids"].shape[0])
            self._ccot_tokens = getattr(self, "_ccot_tokens", 0) + int(inputs["attention_mask"].sum())
            return super().training_step(model, inputs, num_items_in_batch)

        def log(self, logs: dict[str, float], start_time: float | None = None) -> None:
            if "loss" in logs:
                now = time.perf_counter()
                last = getattr(self, "_ccot_last_log", None)
                counts = torch.tensor([getattr(self, "_ccot_samples", 0), getattr(self, "_ccot_tokens", 0)],
                                      dtype=torch.float64, device=self.args.device)
                counts = self.accelerator.reduce(counts, reduction="sum")
                if last is not None and now > last:
                    logs["samples_per_s"] = round(float(counts[0]) / (now - last), 3)
                    logs["tokens_per_s"] = round(float(counts[1]) / (now - last), 1)
                self._ccot_samples, self._ccot_tokens, self._ccot_last_log = 0, 0, now
            super().log(logs, start_time)

    return CCoTTrainer


def _callbacks(out_dir: Path, stop_after: int | None, is_main: bool):
    from tqdm.auto import tqdm
    from transformers import TrainerCallback

    class JsonlLogger(TrainerCallback):
        """Appends every training log to ``train_log.jsonl`` (main process only)."""

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not state.is_world_process_zero or not logs:
                return
            row = {"step": state.global_step, "epoch": round(float(state.epoch or 0), 4)}
            keymap = {"loss": "loss", "learning_rate": "lr", "grad_norm": "grad_norm",
                      "samples_per_s": "samples_per_s", "tokens_per_s": "tokens_per_s",
                      "train_loss": "train_loss", "train_runtime": "train_runtime_s"}
            row.update({new: logs[old] for old, new in keymap.items() if old in logs})
            with open(out_dir / "train_log.jsonl", "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")

    class ProgressBar(TrainerCallback):
        """A tqdm bar over optimizer steps showing loss and samples/s (single process / rank 0)."""

        bar = None

        def on_train_begin(self, args, state, control, **kwargs):
            if state.is_world_process_zero:
                self.bar = tqdm(total=state.max_steps, initial=state.global_step, desc="train", dynamic_ncols=True)

        def on_step_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.update(state.global_step - self.bar.n)

        def on_log(self, args, state, control, logs=None, **kwargs):
            if self.bar is not None and logs and "loss" in logs:
                post = {"loss": f"{logs['loss']:.4f}"}
                if "samples_per_s" in logs:
                    post["samples/s"] = f"{logs['samples_per_s']:.2f}"
                self.bar.set_postfix(post)

        def on_train_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.close()

    class StopAfter(TrainerCallback):
        """``train.debug_stop_after_steps``: save a checkpoint and stop, as if the job was killed there."""

        def on_step_end(self, args, state, control, **kwargs):
            if stop_after is not None and state.global_step >= stop_after:
                control.should_save = True
                control.should_training_stop = True

    cbs = [JsonlLogger(), StopAfter()]
    if is_main:
        cbs.append(ProgressBar())
    return cbs


def _checkpointing_args(on: bool) -> dict[str, Any]:
    """Activation checkpointing kwargs under the name this transformers version uses."""
    import dataclasses

    from transformers import TrainingArguments

    kwargs = {"use_reentrant": False} if on else None  # non-reentrant: works with frozen inputs (LoRA)
    names = {f.name for f in dataclasses.fields(TrainingArguments)}
    prefix = "activation_checkpointing" if "activation_checkpointing" in names else "gradient_checkpointing"
    return {prefix: on, f"{prefix}_kwargs": kwargs}


def training_arguments(cfg: DictConfig, out_dir: Path, bf16: bool):
    """The ``TrainingArguments`` of a ccot ``train`` config (creating them sets up the processes)."""
    from transformers import TrainingArguments

    t = cfg.train
    tensorboard = importlib.util.find_spec("tensorboard") is not None
    return TrainingArguments(
        output_dir=str(out_dir),
        per_device_train_batch_size=int(t.per_device_batch_size),
        gradient_accumulation_steps=int(t.grad_accum),
        num_train_epochs=float(t.epochs),
        max_steps=int(t.max_steps) if t.max_steps is not None else -1,
        optim=str(t.optimizer),
        learning_rate=float(t.lr),
        weight_decay=float(t.weight_decay),
        adam_beta1=float(t.adam_betas[0]),
        adam_beta2=float(t.adam_betas[1]),
        lr_scheduler_type=str(t.lr_scheduler),
        warmup_steps=float(t.warmup_ratio),  # a float in [0, 1) is a ratio of the total steps
        max_grad_norm=float(t.max_grad_norm),
        bf16=bf16,
        use_cpu=not torch.cuda.is_available(),
        **_checkpointing_args(bool(t.gradient_checkpointing)),
        logging_steps=int(t.logging_steps),
        save_strategy="steps",
        save_steps=int(t.save_steps),
        save_total_limit=t.save_total_limit,
        seed=int(cfg.seed),
        data_seed=int(cfg.seed),
        dataloader_num_workers=int(t.dataloader_num_workers),
        remove_unused_columns=False,  # the collator's pixel_values / image_grid_thw / mm_token_type_ids
        label_names=["labels"],
        report_to=["tensorboard"] if tensorboard else "none",
        disable_tqdm=True,  # our own bar shows loss and samples/s
        ddp_find_unused_parameters=False,
    )


# --------------------------------------------------------------------------- the recipe


def run(cfg: DictConfig) -> int:
    """LoRA fine-tuning of Qwen2.5-VL on C-CoT records.

    ``ccot train data.dataset=DIR out_dir=OUT [experiment=ccot_full|wo_cot|wo_cf|wo_meta]
    [model=qwen2_5_vl_7b] [resume=true|overwrite=true]``; multi-GPU:
    ``accelerate launch --config_file configs/accelerate/ddp_4gpu.yaml -m ccot.cli train ...``.
    Writes the adapter, processor, config.yaml, preflight.json, train_log.jsonl and checkpoints
    to ``out_dir`` (see docs/training.md).
    """
    from accelerate import PartialState
    from transformers import PrinterCallback, set_seed

    from ccot.jsonl import read_records
    from ccot.model.collate import SFTCollator
    from ccot.model.loading import load_model, load_processor, resolve_model_path
    from ccot.model.lora import apply_lora
    from ccot.train.data import SFTDataset, preflight

    # 1) fail fast: config and out_dir policy, before any model or process-group work
    dataset_dir, out_dir, last_ckpt = validate(cfg)
    bf16 = _precision(cfg.train)
    args = training_arguments(cfg, out_dir, bf16)  # sets up the process group (torchrun / accelerate launch)
    _ = args.world_size
    state = PartialState()  # the state the Trainer will use
    is_main = state.is_main_process
    logging.basicConfig(level=logging.INFO if is_main else logging.WARNING, format="%(message)s")
    state.wait_for_everyone()  # every rank has checked out_dir before rank 0 writes into it
    if is_main:
        if bool(cfg.get("overwrite", False)) and out_dir.exists():
            shutil.rmtree(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(cfg, out_dir / "config.yaml", resolve=True)
    state.wait_for_everyone()
    if cfg.resume:
        print(f"resume: {'from ' + last_ckpt if last_ckpt else 'no checkpoint in ' + str(out_dir) + ', starting fresh'}")
    set_seed(int(cfg.seed))

    # 2) model path and processor (the tiny model is built on the fly when missing)
    with state.main_process_first():
        model_path = resolve_model_path(cfg.model)
    d = cfg.data
    processor = load_processor(model_path, d.min_pixels, d.max_pixels)

    # 3) data preflight: exact token counts, no truncation, no substitution
    records = read_records(dataset_dir / "train.jsonl")
    report = preflight(records, processor, d.variant, d.min_pixels, d.max_pixels, int(d.max_length),
                       bool(d.skip_overlong))
    if is_main:
        print(report.summary())
        (out_dir / "preflight.json").write_text(json.dumps(
            {**report.stats(), "variant": d.variant, "skipped_ids": report.skipped}, indent=2))
    if not report.examples:
        raise ConfigError(f"no training sample left after the preflight ({len(report.skipped)} skipped as over-long)")
    train_ds = SFTDataset(report.examples, processor, d.min_pixels, d.max_pixels)

    # 4) model + LoRA (vision tower frozen; adapters on the language model only)
    t = cfg.train
    model = load_model(model_path, dtype=torch.bfloat16 if bf16 else torch.float32,
                       attn_implementation=cfg.model.get("attn_implementation"))
    model.config.use_cache = False
    model = apply_lora(model, cfg.lora)
    if is_main:
        model.print_trainable_parameters()

    # 5) trainer
    world = args.world_size
    steps_per_epoch = math.ceil(len(train_ds) / (int(t.per_device_batch_size) * world * int(t.grad_accum)))
    trainer = _make_trainer_class()(
        model=model,
        args=args,
        train_dataset=train_ds,
        data_collator=SFTCollator(pad_token_id=processor.tokenizer.pad_token_id),
        processing_class=processor,
        callbacks=_callbacks(out_dir, t.debug_stop_after_steps, is_main),
    )
    trainer.remove_callback(PrinterCallback)  # logs go to train_log.jsonl and the bar, not raw dicts
    if is_main:
        total = int(t.max_steps) if t.max_steps is not None else steps_per_epoch * math.ceil(float(t.epochs))
        print(f"training {len(train_ds)} samples x {t.epochs} epochs on {world} process(es): "
              f"{steps_per_epoch} optimizer steps per epoch, ~{total} steps, bf16={bf16}, "
              f"effective batch {int(t.per_device_batch_size) * world * int(t.grad_accum)}")

    # 6) train (resume from the last checkpoint, same data order: seeded sampler + skipped batches)
    result = trainer.train(resume_from_checkpoint=last_ckpt)
    stopped_early = t.debug_stop_after_steps is not None and trainer.state.global_step < trainer.state.max_steps

    # 7) save: adapter + processor (a debug stop leaves only its checkpoint, like a killed job)
    if not stopped_early:
        trainer.save_model(str(out_dir))
        if is_main:
            processor.save_pretrained(str(out_dir))
            summary = {"final": True, "step": trainer.state.global_step, "train_loss": result.training_loss,
                       "config_hash": config_hash(cfg), "model_path": model_path,
                       "samples": len(train_ds), "skipped_overlong": len(report.skipped)}
            with open(out_dir / "train_log.jsonl", "a", encoding="utf-8") as f:
                f.write(json.dumps(summary) + "\n")
            print(f"adapter and processor saved to {out_dir}")
    state.wait_for_everyone()
    return 0
