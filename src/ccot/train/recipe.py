"""LoRA fine-tuning of Qwen2.5-VL on DeepAccident-CCoT records: THE training recipe.

Read top to bottom: :func:`run` validates the config (pydantic, before anything heavy), decides
what a resumed run continues from, resolves the model (the tiny base is pre-trained on the train
split when needed), runs the data preflight on the train and val splits, loads the model and
applies LoRA, then trains with the transformers ``Trainer`` (single process, or multi-GPU /
DeepSpeed / FSDP under ``accelerate launch``), evaluating the val-split answer loss every
``train.eval_every_steps``, and saves the adapter.

Outputs in ``out_dir``:

- ``adapter_model.safetensors`` + ``adapter_config.json`` (``save_pretrained``) and the processor;
- ``config.yaml``: the resolved config; ``preflight.json``: length distribution, skips, drops;
- ``train_log.jsonl``: one line per logging step (step, epoch, loss, lr, grad_norm, samples/s,
  tokens/s), one per evaluation (step, val_loss), then a final summary line; each (kind, step)
  appears once, also across resumptions;
- ``loss.png``: train and val loss against the step;
- ``checkpoint-<step>/`` every ``train.save_steps`` optimizer steps (``resume=true`` continues from
  the last readable one with the same data order); ``runs/`` TensorBoard logs when installed.

A non-empty ``out_dir`` is refused unless ``resume=true`` (continue) or ``overwrite=true`` (replace a
previous ccot run). A finished run resumed with the same length settings says so and does nothing.
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import time
import warnings
from pathlib import Path
from typing import Any, Literal, NamedTuple

import torch
from omegaconf import DictConfig, OmegaConf
from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from ccot.config import ConfigError, apply_aliases, config_hash, to_container, validate_config
from ccot.config_models import ModelNode, StrictSection
from ccot.experiment import Comparison, check_labeller
from ccot.jsonl import naming_file
from ccot.outputs import Replacement, is_main_process, launch_world_size, main_process_lock
from ccot.train.arguments import (
    ENGINES,
    agree_launcher_precision,
    checkpointing_args,
    launch_engine,
    require_launch_extras,
    resolve_bf16,
)

log = logging.getLogger(__name__)

# Keys that may change between an interrupted run and its resumption.
_RESUME_FREE_KEYS = {"resume", "overwrite", "strict_versions", "train.debug_stop_after_steps", "train.max_steps", "train.epochs",
                     "train.save_steps", "train.logging_steps", "train.dataloader_num_workers",
                     "train.eval_every_steps", "train.tensorboard", "data.verify_images", "model.cache_dir"}
# Keys that may change on resume when the effective batch (per_device_batch_size x grad_accum x GPUs) stays
# the same, e.g. 4 GPUs x grad_accum 4 resumed as 8 GPUs x grad_accum 2: the optimizer steps are the same.
_BATCH_KEYS = {"train.per_device_batch_size", "train.grad_accum"}
LAUNCH_FILE = "launch.json"  # the world size (processes) and engine the run was last launched with, beside config.yaml
LOG_FILE = "train_log.jsonl"
_CHECKPOINT = re.compile(r"^checkpoint-(\d+)$")

__all__ = ["ConfigError", "run", "validate"]


# --------------------------------------------------------------------------- config schema


class TrainSection(StrictSection):
    optimizer: str
    lr: float = Field(gt=0)
    weight_decay: float = Field(ge=0)
    adam_betas: tuple[float, float]
    lr_scheduler: str
    warmup_ratio: float = Field(ge=0, lt=1)
    epochs: float = Field(gt=0)
    max_steps: int | None = Field(default=None, gt=0)
    per_device_batch_size: int = Field(gt=0)
    grad_accum: int = Field(gt=0)
    max_grad_norm: float = Field(ge=0)
    bf16: Literal["auto"] | StrictBool
    gradient_checkpointing: StrictBool
    logging_steps: int = Field(gt=0)
    save_steps: int = Field(gt=0)
    save_total_limit: int | None = Field(gt=0)
    dataloader_num_workers: int = Field(ge=0)
    debug_stop_after_steps: int | None = Field(gt=0)
    eval_every_steps: int | None = Field(gt=0)
    tensorboard: Literal["auto"] | StrictBool = "auto"  # auto: when installed | true: required | false: never

    @field_validator("adam_betas")
    @classmethod
    def _betas(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.0 <= b < 1.0 for b in v):
            raise ValueError("both betas must be in [0, 1)")
        return v


class DataSection(StrictSection):
    dataset: str
    variant: str
    min_pixels: int | None = Field(gt=0)
    max_pixels: int | None = Field(gt=0)
    max_length: int = Field(gt=0)
    skip_overlong: StrictBool
    drop_leaf_unsafe: StrictBool
    verify_images: StrictBool

    @field_validator("variant")
    @classmethod
    def _variant(cls, v: str) -> str:
        from ccot.labels.schema import VARIANTS

        if v not in VARIANTS:
            raise ValueError(f"expected one of {list(VARIANTS)}")
        return v


class LoraSection(StrictSection):
    r: int = Field(gt=0)
    alpha: float = Field(gt=0)
    dropout: float = Field(ge=0, lt=1)
    target_modules: list[str] = Field(min_length=1)
    bias: Literal["none", "all", "lora_only"]
    modules_to_save: list[str]
    train_merger: StrictBool


class TrainConfig(BaseModel):
    """The composed ``configs/train.yaml``: wrong types and ranges are refused naming the key. Validated once
    (:func:`train_config`); every step of the recipe reads this object, never the raw config again (which is
    only saved, as ``config.yaml``, and hashed)."""

    model_config = ConfigDict(extra="allow")
    out_dir: str
    resume: StrictBool
    overwrite: StrictBool
    strict_versions: StrictBool = False
    seed: int
    data_root: str | None = None
    comparison: Comparison | None = None  # comparison=paper: the dataset must carry its labeller
    model: ModelNode
    lora: LoraSection
    train: TrainSection
    data: DataSection


class Validated(NamedTuple):
    """What :func:`validate` found: the folders, where a resumed run continues, and the checked config."""

    dataset_dir: Path
    out_dir: Path
    resume_from: str | None  # the checkpoint a resumed run continues from
    finished: dict[str, Any] | None  # the final log row of a finished run that resume=true would only repeat
    config: TrainConfig


# --------------------------------------------------------------------------- validation


def train_config(cfg: DictConfig) -> TrainConfig:
    """The validated config of ``ccot train`` (no file is read): required keys, types and ranges.

    ``dataset=DIR``, the name every stage reads the folder by, is moved to ``data.dataset`` in ``cfg`` (one place,
    so a resumed run's ``config.yaml`` compares equal whichever spelling was used).

    Raises:
        ConfigError: a missing or mistyped key (e.g. ``overwrite=no``), a value out of range.
    """
    apply_aliases(cfg, {"dataset": "data.dataset"}, "ccot train")
    if OmegaConf.is_missing(cfg.data, "dataset"):
        raise ConfigError("dataset is required: the folder with train.jsonl from `ccot build` (dataset=DIR)")
    if OmegaConf.is_missing(cfg, "out_dir"):
        raise ConfigError("out_dir is required (out_dir=DIR)")
    checked = validate_config(cfg, TrainConfig)
    require_launch_extras("ccot train", checked.train.tensorboard)  # before any output: exit 2 naming the extra
    if checked.model.min_pixels > checked.model.max_pixels:
        raise ConfigError(f"model.min_pixels={checked.model.min_pixels} exceeds model.max_pixels={checked.model.max_pixels}")
    return checked


def validate(cfg: DictConfig, checked: TrainConfig | None = None) -> Validated:
    """Fail fast, before any model or distributed work: types and ranges (:func:`train_config`, unless ``checked``
    is given), the dataset (and under ``comparison=paper`` its labeller), the out_dir policy, the resume point.

    Raises:
        ConfigError: missing or mistyped keys, missing dataset, a dataset of another labeller than the
            comparison's, a non-empty ``out_dir`` without ``resume=true`` / ``overwrite=true``, or no readable
            checkpoint.
    """
    checked = checked if checked is not None else train_config(cfg)
    dataset = Path(checked.data.dataset).expanduser()
    if not (dataset / "train.jsonl").is_file():
        raise ConfigError(f"dataset={dataset} has no train.jsonl (build one with `ccot build ... dataset={dataset}`)")
    check_labeller(checked.comparison, dataset, "comparison")  # before any model: a wrong build is refused here
    if checked.train.eval_every_steps is not None and not (dataset / "val.jsonl").is_file():
        raise ConfigError(f"train.eval_every_steps={checked.train.eval_every_steps} but {dataset} has no val.jsonl; "
                          "set train.eval_every_steps=null or build a val split")
    out_dir = Path(checked.out_dir).expanduser()
    if checked.resume and checked.overwrite:
        raise ConfigError("resume=true and overwrite=true contradict each other; pick one")
    last, finished = None, None
    if out_dir.exists() and any(out_dir.iterdir()):
        if checked.resume:
            _check_resume_config(cfg, out_dir)
            finished = finished_run(out_dir, checked)
            if finished is None:
                last = resume_checkpoint(out_dir)
            if last is not None:
                _check_resume_engine(out_dir, Path(last))
        elif checked.overwrite:
            if not (out_dir / "config.yaml").is_file():
                raise ConfigError(f"overwrite=true but {out_dir} does not look like a ccot training run (no config.yaml); "
                                  "remove it yourself or pick another out_dir")
        elif not unstarted_run(out_dir):
            raise ConfigError(f"out_dir {out_dir} is not empty; pass resume=true to continue the run there, "
                              "overwrite=true to replace it, or choose another out_dir")
    return Validated(dataset, out_dir, last, finished, checked)


# What a run leaves before its first optimizer step (a killed preflight); nothing in it can be resumed.
_UNSTARTED_ENTRIES = {"config.yaml", "preflight.json", LOG_FILE, "runs", ".ccot-replaced.json"}


def unstarted_run(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds only what a ``ccot train`` killed before its first step wrote
    (``config.yaml``, ``preflight.json``, no logged step, no checkpoint): a plain retry replaces it."""
    if not (out_dir / "config.yaml").is_file():
        return False
    if any(p.name not in _UNSTARTED_ENTRIES for p in out_dir.iterdir()):
        return False
    try:
        return not any(row_kind(r) in ("train", "val", "final") for r in read_log(out_dir))
    except ValueError:  # an unreadable log: leave the folder to the user
        return False


class _FolderGuard:
    """Leaves ``out_dir`` as the run found it when training fails before it has something to keep.

    - a new run (absent or empty ``out_dir``, or one :func:`unstarted_run` left): until its first
      optimizer step, a failure removes what it wrote;
    - ``overwrite=true``: the old run waits in ``.<name>.replaced`` (:class:`ccot.outputs.Replacement`)
      until the new run's first checkpoint (or its final adapter); a failure before that restores it;
    - ``resume=true``: nothing to undo (the retry is ``resume=true`` again).
    """

    def __init__(self, out_dir: Path, resume: bool, overwrite: bool) -> None:
        self.out_dir = out_dir
        self.replacement: Replacement | None = None
        self.existed = out_dir.exists()
        self.stepped = bool(resume)
        self.saved = bool(resume)
        if resume:  # resume=true on an absent folder starts fresh (a requeued job that never saved)
            out_dir.mkdir(parents=True, exist_ok=True)
            return
        occupied = self.existed and any(out_dir.iterdir())
        if occupied and (overwrite or unstarted_run(out_dir)):
            if not overwrite:
                print(f"{out_dir} holds a run that stopped before its first step (config.yaml, no logged step, "
                      "no checkpoint): starting afresh")
            self.replacement = Replacement(out_dir, None, "train")
            if overwrite:
                print(f"overwrite: the previous run is kept in {self.replacement.aside} until this run's first "
                      "checkpoint, and restored if this run fails before it")
        out_dir.mkdir(parents=True, exist_ok=True)

    def on_step(self) -> None:
        self.stepped = True

    def on_save(self) -> None:
        self.stepped = self.saved = True
        if self.replacement is not None:
            self.replacement.commit()

    def rollback(self) -> None:
        if self.replacement is not None and not self.saved:
            self.replacement.restore()
            print(f"train failed before its first checkpoint: {self.out_dir} holds the previous run again")
        elif self.replacement is None and not self.stepped:
            if self.existed:
                for entry in self.out_dir.iterdir():
                    shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
            else:
                shutil.rmtree(self.out_dir, ignore_errors=True)
            print(f"train failed before its first step: {self.out_dir} was left as it was found")


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _launch_record(out_dir: Path) -> dict[str, Any]:
    path = out_dir / LAUNCH_FILE
    if not path.is_file():
        return {}
    with naming_file(path):
        return json.loads(path.read_text(encoding="utf-8"))


def saved_world_size(out_dir: Path) -> int | None:
    """The world size ``launch.json`` records for a run (None for a run written before ccot recorded it)."""
    record = _launch_record(out_dir)
    return int(record["world_size"]) if "world_size" in record else None


def saved_engine(out_dir: Path, checkpoint: Path) -> str | None:
    """The engine the run's checkpoints were written under: ``launch.json``'s, or for a run recorded before ccot
    wrote it, ``zero?`` when ``checkpoint`` holds DeepSpeed's ``global_step*`` folder (None otherwise: unknown)."""
    engine = _launch_record(out_dir).get("engine")
    if engine is None and any(checkpoint.glob("global_step*")):
        return "zero?"
    return engine


def _check_resume_engine(out_dir: Path, checkpoint: Path) -> None:
    """Refuse a resume of ``checkpoint`` under another engine, and a ZeRO or FSDP checkpoint on another world size.

    Each engine keeps the optimizer state in its own files, which the others do not read: torch's ``optimizer.pt``
    (one process, DDP), DeepSpeed's ``global_step<N>/`` (partitioned per rank), FSDP's ``optimizer.bin``; the
    Trainer would start a fresh optimizer or fail on them. DDP on another world size is the effective-batch
    rule of :func:`_check_resume_config`.
    """
    was_engine, was_world = saved_engine(out_dir, checkpoint), saved_world_size(out_dir)
    engine, world = launch_engine(), launch_world_size()
    if was_engine is None:
        return
    saved = ENGINES.get(was_engine, "DeepSpeed ZeRO")
    where = f"{checkpoint} was written under {saved} on {was_world} process(es)"
    if (was_engine == "zero?" and not engine.startswith("zero")) or (was_engine != "zero?" and was_engine != engine):
        raise ConfigError(
            f"resume=true under {ENGINES.get(engine, engine)}, but {where}: each engine saves the optimizer state in "
            "its own files (torch's optimizer.pt for one process and DDP, DeepSpeed's global_step<N>/ partitioned "
            "per rank, FSDP's optimizer.bin) and the others do not read them; resume with the launch config that "
            "started the run, or start a new out_dir")
    if engine != "ddp" and was_world is not None and was_world != world:
        why = ("its optimizer state is partitioned per rank (or convert it with DeepSpeed's universal checkpoint "
               "tools)" if engine.startswith("zero") else "resuming FSDP on another world size is not tested")
        raise ConfigError(f"resume=true on {world} process(es), but {where}; resume it on {was_world}: {why}")


def _check_resume_config(cfg: DictConfig, out_dir: Path) -> None:
    """Refuse a resume whose config differs from the saved one, except in the free keys and in a batch layout
    with the same effective batch."""
    saved_path = out_dir / "config.yaml"
    if not saved_path.is_file():
        return
    saved = _flat(to_container(OmegaConf.load(saved_path)))
    now = _flat(to_container(cfg))
    diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k) and k not in _RESUME_FREE_KEYS)
    other = [k for k in diff if k not in _BATCH_KEYS]
    if other:
        raise ConfigError(
            f"resume=true but the config differs from {saved_path} in {other}; "
            "resume with the same settings or start a new out_dir"
        )
    world, was = launch_world_size(), saved_world_size(out_dir)
    if not diff and was in (None, world):
        return
    if was is None:
        raise ConfigError(f"resume=true changes {diff} but {out_dir / LAUNCH_FILE} (the world size the run was launched "
                          "with) is missing, so the effective batch cannot be checked; resume with the saved settings")
    before = (int(saved["train.per_device_batch_size"]), int(saved["train.grad_accum"]), was)
    after = (int(now["train.per_device_batch_size"]), int(now["train.grad_accum"]), world)
    if math.prod(before) != math.prod(after):
        raise ConfigError(
            "resume=true changes the effective batch (train.per_device_batch_size x train.grad_accum x processes) from "
            f"{' x '.join(map(str, before))} = {math.prod(before)} to {' x '.join(map(str, after))} = {math.prod(after)}; "
            f"keep it at {math.prod(before)} (e.g. halve train.grad_accum when doubling the GPUs) or start a new out_dir")
    log.warning("resume: batch layout %s -> %s (per device x accumulation x processes), effective batch %d unchanged",
                before, after, math.prod(after))


# --------------------------------------------------------------------------- resume: checkpoints and the log


def checkpoint_problem(ckpt: Path) -> str | None:
    """Why ``ckpt`` cannot be resumed from, or ``None``: every file the Trainer loads is read once.

    ``trainer_state.json`` must parse; every ``*.pt`` / ``*.pth`` (optimizer, scheduler, RNG
    states) must load with ``torch.load(weights_only=True)``, as the Trainer loads it; every
    ``*.safetensors`` (the adapter) must load.
    """
    from safetensors.torch import load_file
    from transformers.trainer_pt_utils import safe_globals  # the allow-list the Trainer loads RNG states with

    state = ckpt / "trainer_state.json"
    if not state.is_file():
        return "no trainer_state.json"
    try:
        json.loads(state.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return f"trainer_state.json: {exc}"
    for f in sorted(ckpt.iterdir()):
        try:
            if f.suffix in (".pt", ".pth"):
                with safe_globals():
                    torch.load(f, map_location="cpu", weights_only=True)
            elif f.suffix == ".safetensors":
                load_file(f)
        except Exception as exc:  # torch / safetensors raise several types for cut or corrupt files
            return f"{f.name}: {type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
    return None


def resume_checkpoint(out_dir: Path) -> str | None:
    """The newest readable ``checkpoint-<step>`` of ``out_dir`` (``None`` if there is none).

    An unreadable checkpoint (a truncated ``optimizer.pt`` after a crash while saving) is passed
    over with a warning naming the file, and the previous one is used.

    Raises:
        ConfigError: checkpoints exist but none is readable.
    """
    ckpts = sorted((int(m.group(1)), p) for p in out_dir.iterdir()
                   if p.is_dir() and (m := _CHECKPOINT.match(p.name)))
    problems = []
    for _, path in reversed(ckpts):
        problem = checkpoint_problem(path)
        if problem is None:
            for bad, why in problems:
                msg = f"resume: {bad} is unreadable ({why}); resuming from the previous checkpoint {path.name}"
                warnings.warn(msg, stacklevel=2)
                log.warning(msg)
            return str(path)
        problems.append((path.name, problem))
    if problems:
        listed = "; ".join(f"{name}: {why}" for name, why in problems)
        raise ConfigError(f"resume=true but no checkpoint in {out_dir} is readable ({listed}); "
                          "remove them to start afresh, or overwrite=true")
    return None


def read_log(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of ``train_log.jsonl`` (an unterminated last line from a killed run is dropped)."""
    path = out_dir / LOG_FILE
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").split("\n")[:-1]:
        if line.strip():
            rows.append(json.loads(line))
    return rows


def row_kind(row: dict[str, Any]) -> str:
    """``train`` (a logging step), ``val`` (an evaluation), ``summary`` (the Trainer's end row) or ``final``."""
    if row.get("final"):
        return "final"
    if "val_loss" in row:
        return "val"
    if "loss" in row:
        return "train"
    return "summary"


def prune_log(out_dir: Path, resume_step: int) -> int:
    """Keep the log rows up to ``resume_step`` (the checkpoint resumed from); the resumed run rewrites the rest.

    Returns:
        int: the number of rows removed.
    """
    rows = read_log(out_dir)
    keep = [r for r in rows if row_kind(r) in ("train", "val") and int(r["step"]) <= resume_step]
    with open(out_dir / LOG_FILE, "w", encoding="utf-8") as f:
        for r in keep:
            f.write(json.dumps(r) + "\n")
    return len(rows) - len(keep)


def finished_run(out_dir: Path, tc: TrainConfig) -> dict[str, Any] | None:
    """The final log row of a completed run in ``out_dir`` trained to the same length as ``tc`` asks, else ``None``."""
    final = next((r for r in reversed(read_log(out_dir)) if row_kind(r) == "final"), None)
    if final is None or not (out_dir / "adapter_config.json").is_file():
        return None
    same_length = final.get("max_steps_cfg") == tc.train.max_steps and final.get("epochs_cfg") == float(tc.train.epochs)
    return final if same_length else None


# --------------------------------------------------------------------------- trainer pieces


def answer_token_loss(outputs, labels: torch.Tensor, num_items_in_batch: torch.Tensor | None = None) -> torch.Tensor:
    """The training loss (the Trainer's ``compute_loss_func``): cross-entropy summed over the micro-batch's answer
    tokens, divided by the answer tokens of the whole optimizer step, every accumulation step on every process.

    ``num_items_in_batch`` is that count: the Trainer sums it over the accumulation steps and the processes, and
    multiplies the loss by the process count that DDP, DeepSpeed and FSDP average the gradients over. The step's
    loss is thus the mean cross-entropy per answer token of its effective batch, the same for one process with
    ``per_device_batch_size=4`` as for 2 processes x 2 or 2 x 1 x ``grad_accum=2``, under every engine. Qwen2.5-VL
    opts out of that count (``accepts_loss_kwargs = False``): without this function each micro-batch's loss would be
    its own token mean, averaged over accumulation steps and processes, so the weighting moved with the layout.
    The loss is transformers' own causal-LM loss (``ForCausalLMLoss``: position t predicts ``labels[t + 1]``).
    """
    from transformers.loss.loss_utils import ForCausalLMLoss

    logits = outputs["logits"] if isinstance(outputs, dict) else outputs.logits
    return ForCausalLMLoss(logits, labels, vocab_size=logits.shape[-1], num_items_in_batch=num_items_in_batch)


def answer_token_stats(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Per sample, ``(sum of the cross-entropy over its answer tokens, number of answer tokens)``, float64, shape (B, 2).

    The tokens :func:`answer_token_loss` scores (``ForCausalLMLoss``; ``-100`` is ignored), one sample at a time,
    so at most one sample's logits are upcast to float32.
    """
    from transformers.loss.loss_utils import ForCausalLMLoss

    rows = []
    for i in range(logits.shape[0]):
        one = torch.ones((), dtype=torch.float32, device=logits.device)  # a count of 1: ForCausalLMLoss sums
        ce = ForCausalLMLoss(logits[i : i + 1], labels[i : i + 1], vocab_size=logits.shape[-1], num_items_in_batch=one)
        rows.append(torch.stack([ce.detach().double(), (labels[i, 1:] != -100).sum().double()]))
    return torch.stack(rows)


def answer_loss_metric(prediction) -> dict[str, float]:
    """The val answer loss from the gathered :func:`answer_token_stats`: all answer tokens' cross-entropy / their count
    (the Trainer logs it as ``eval_loss``)."""
    import numpy as np

    stats = np.asarray(prediction.predictions, dtype=np.float64).reshape(-1, 2)
    return {"loss": float(stats[:, 0].sum() / max(stats[:, 1].sum(), 1.0))}


def _make_trainer_class():
    from transformers import Trainer

    class CCoTTrainer(Trainer):
        """``Trainer`` that also logs samples/s and tokens/s (summed over processes), and whose val loss is the
        cross-entropy per answer token of the whole val split (:meth:`prediction_step`)."""

        def prediction_step(self, model, inputs, prediction_loss_only, ignore_keys=None):
            """Each val sample's (summed answer-token cross-entropy, answer tokens), returned as the step's
            "predictions" (and "labels", so that the Trainer calls :func:`answer_loss_metric` with them).

            The Trainer gathers them over processes and drops the samples its even batches repeat; the metric
            divides the sums. The Trainer's own ``eval_loss`` averages per-batch means, which moves with the
            batch size, the process count and padding; this one is the same for every layout and engine.
            """
            inputs = self._prepare_inputs(inputs)
            features = {k: v for k, v in inputs.items() if k != "labels"}
            with torch.no_grad(), self.compute_loss_context_manager():
                logits = model(**features).logits
            stats = answer_token_stats(logits, inputs["labels"])
            return None, stats, stats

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


def _callbacks(out_dir: Path, stop_after: int | None, is_main: bool, guard: _FolderGuard | None = None):
    from tqdm.auto import tqdm
    from transformers import TrainerCallback

    class JsonlLogger(TrainerCallback):
        """Appends every training and evaluation log to ``train_log.jsonl`` (main process), each (kind, step) once."""

        keymap = {"loss": "loss", "learning_rate": "lr", "grad_norm": "grad_norm",
                  "samples_per_s": "samples_per_s", "tokens_per_s": "tokens_per_s",
                  "eval_loss": "val_loss", "eval_runtime": "val_runtime_s",
                  "train_loss": "train_loss", "train_runtime": "train_runtime_s"}

        def __init__(self):
            self.seen = {(row_kind(r), int(r["step"])) for r in read_log(out_dir) if "step" in r}

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not state.is_world_process_zero or not logs:
                return
            row = {"step": state.global_step, "epoch": round(float(state.epoch or 0), 4)}
            row.update({new: logs[old] for old, new in self.keymap.items() if old in logs})
            key = (row_kind(row), row["step"])
            if key in self.seen:  # e.g. the evaluation at the start of a resumed run
                return
            self.seen.add(key)
            with naming_file(out_dir / LOG_FILE), open(out_dir / LOG_FILE, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")

    class ProgressBar(TrainerCallback):
        """A tqdm bar over optimizer steps showing loss, val loss and samples/s (single process / rank 0)."""

        bar = None
        post: dict[str, str] = {}

        def on_train_begin(self, args, state, control, **kwargs):
            if state.is_world_process_zero:
                self.bar = tqdm(total=state.max_steps, initial=state.global_step, desc="train", dynamic_ncols=True)

        def on_step_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.update(state.global_step - self.bar.n)

        def on_log(self, args, state, control, logs=None, **kwargs):
            if self.bar is None or not logs:
                return
            if "loss" in logs:
                self.post["loss"] = f"{logs['loss']:.4f}"
                if "samples_per_s" in logs:
                    self.post["samples/s"] = f"{logs['samples_per_s']:.2f}"
            if "eval_loss" in logs:
                self.post["val_loss"] = f"{logs['eval_loss']:.4f}"
            self.bar.set_postfix(self.post)

        def on_train_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.close()

    class StopAfter(TrainerCallback):
        """``train.debug_stop_after_steps``: save a checkpoint and stop, as if the job was killed there."""

        def on_step_end(self, args, state, control, **kwargs):
            if stop_after is not None and state.global_step >= stop_after:
                control.should_save = True
                control.should_training_stop = True

    class Guard(TrainerCallback):
        """Tells the folder guard when the run has a step, and a checkpoint, of its own."""

        def on_step_end(self, args, state, control, **kwargs):
            if guard is not None:
                guard.on_step()

        def on_save(self, args, state, control, **kwargs):
            if guard is not None:
                guard.on_save()

    cbs = [JsonlLogger(), StopAfter(), Guard()]
    if is_main:
        cbs.append(ProgressBar())
    return cbs


def training_arguments(tc: TrainConfig, out_dir: Path, bf16: bool):
    """The ``TrainingArguments`` of a ccot ``train`` config (creating them sets up the processes)."""
    from transformers import TrainingArguments

    t = tc.train
    from ccot.extras import installed

    tensorboard = installed("tensorboard") if t.tensorboard == "auto" else bool(t.tensorboard)
    evaluate = t.eval_every_steps is not None
    return TrainingArguments(
        output_dir=str(out_dir),
        per_device_train_batch_size=int(t.per_device_batch_size),
        per_device_eval_batch_size=int(t.per_device_batch_size),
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
        **checkpointing_args(bool(t.gradient_checkpointing)),
        logging_steps=int(t.logging_steps),
        eval_strategy="steps" if evaluate else "no",
        eval_steps=int(t.eval_every_steps) if evaluate else None,
        eval_on_start=evaluate,  # the val loss before any update: the first point of the curve
        prediction_loss_only=False,  # what is gathered is 2 numbers per sample (answer_token_stats), never logits
        save_strategy="steps",
        save_steps=int(t.save_steps),
        save_total_limit=t.save_total_limit,
        seed=int(tc.seed),
        data_seed=int(tc.seed),
        dataloader_num_workers=int(t.dataloader_num_workers),
        remove_unused_columns=False,  # the collator's pixel_values / image_grid_thw / mm_token_type_ids
        label_names=["labels"],
        report_to=["tensorboard"] if tensorboard else "none",
        disable_tqdm=True,  # our own bar shows loss and samples/s
        ddp_find_unused_parameters=False,
    )


def plot_losses(rows: list[dict[str, Any]], path: Path, title: str = "") -> Path | None:
    """``loss.png``: the train loss of every logging step and the val answer loss of every evaluation.

    Returns:
        Path | None: ``path``, or ``None`` when the log holds no loss yet.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [(r["step"], r["loss"]) for r in rows if row_kind(r) == "train"]
    val = [(r["step"], r["val_loss"]) for r in rows if row_kind(r) == "val"]
    if not train and not val:
        return None
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    if train:
        ax.plot(*zip(*train, strict=True), lw=1.0, alpha=0.8, label="train loss (per logging step)")
    if val:
        ax.plot(*zip(*val, strict=True), "o-", lw=1.6, ms=4, label="val answer loss")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("cross-entropy per answer token")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _model_path(model: ModelNode, dataset_dir: Path, state) -> str:
    """The base model: ``model.path``, or (``path: null`` + ``build_if_missing``) the tiny base pre-trained on the train split."""
    from ccot.model.loading import resolve_model_path

    if model.path is not None:
        return resolve_model_path(model.model_dump())
    if not model.build_if_missing:
        raise ConfigError(f"model.path is null for model={model.name}; give model.path=ID_OR_DIR")
    from ccot.train.tiny_base import ensure_tiny_base

    with state.main_process_first():  # rank 0 builds, the others then find it in the cache
        return str(ensure_tiny_base(model.model_dump(), dataset_dir, progress=state.is_main_process))


# --------------------------------------------------------------------------- the recipe


def run(cfg: DictConfig) -> int:
    """LoRA fine-tuning of Qwen2.5-VL on C-CoT records.

    ``ccot train dataset=DIR out_dir=OUT [experiment=ccot_full|wo_cot|wo_cf|wo_meta]
    [model=qwen2_5_vl_7b] [train=tiny lora=tiny] [resume=true|overwrite=true]``; multi-GPU:
    ``ccot launch-config ddp_4gpu out_dir=launch`` then
    ``accelerate launch --config_file launch/ddp_4gpu.yaml -m ccot.cli train ...``.
    Writes the adapter, processor, config.yaml, preflight.json, train_log.jsonl, loss.png and
    checkpoints to ``out_dir`` (see docs/training.md).
    """
    tc = train_config(cfg)  # the one validated config every step below reads (cfg itself is saved and hashed)
    with main_process_lock(Path(tc.out_dir).expanduser(), "train"):  # a second train / resume on it fails at once
        return _train(cfg, tc)


def _train(cfg: DictConfig, tc: TrainConfig) -> int:
    from accelerate import PartialState

    # 1) fail fast: dataset, out_dir policy, resume point, before any model or process-group work
    dataset_dir, out_dir, last_ckpt, finished, _ = validate(cfg, tc)
    if finished is not None:
        print(f"resume: the run in {out_dir} already finished at step {finished['step']} "
              f"(train_log.jsonl's final line; adapter saved); nothing to do. Raise train.max_steps or "
              "train.epochs to train further, or pass overwrite=true to start again.")
        return 0
    bf16 = resolve_bf16(tc.train.bf16)
    precision_note = agree_launcher_precision(bf16)
    if precision_note and is_main_process():
        print(precision_note)
    args = training_arguments(tc, out_dir, bf16)  # sets up the process group (torchrun / accelerate launch)
    _ = args.world_size
    state = PartialState()  # the state the Trainer will use
    is_main = state.is_main_process
    logging.basicConfig(level=logging.INFO if is_main else logging.WARNING, format="%(message)s")
    state.wait_for_everyone()  # every rank has checked out_dir before rank 0 writes into it
    guard = _FolderGuard(out_dir, tc.resume, tc.overwrite) if is_main else None
    try:
        return _train_guarded(cfg, tc, dataset_dir, out_dir, last_ckpt, args, state, bf16, guard)
    except BaseException:
        if guard is not None:
            guard.rollback()
        raise


def _train_guarded(cfg: DictConfig, tc: TrainConfig, dataset_dir, out_dir, last_ckpt, args, state, bf16, guard) -> int:
    from transformers import PrinterCallback, set_seed

    from ccot.model.collate import SFTCollator
    from ccot.model.loading import load_model, load_processor
    from ccot.model.lora import apply_lora
    from ccot.train.data import SFTDataset, preflight, read_split

    is_main = state.is_main_process
    if is_main:
        with naming_file(out_dir / "config.yaml"):
            OmegaConf.save(cfg, out_dir / "config.yaml", resolve=True)
        with naming_file(out_dir / LAUNCH_FILE):
            (out_dir / LAUNCH_FILE).write_text(json.dumps({"world_size": int(args.world_size), "engine": launch_engine()})
                                               + "\n", encoding="utf-8")
        if tc.resume:
            step = int(_CHECKPOINT.match(Path(last_ckpt).name).group(1)) if last_ckpt else 0
            dropped = prune_log(out_dir, step)
            if dropped:
                print(f"resume: {dropped} log rows after step {step} removed (the resumed run writes them again)")
    state.wait_for_everyone()
    if tc.resume:
        print(f"resume: {'from ' + last_ckpt if last_ckpt else 'no checkpoint in ' + str(out_dir) + ', starting fresh'}")
    set_seed(tc.seed)
    from ccot.versions import check_versions

    train_records = read_split(dataset_dir / "train.jsonl", tc.data_root)
    if is_main:
        check_versions((r.record for r in train_records), dataset_dir, tc.strict_versions, "train")

    # 2) model path and processor (the tiny base is pre-trained on the train split when missing)
    model_path = _model_path(tc.model, dataset_dir, state)
    d = tc.data
    processor = load_processor(model_path, d.min_pixels, d.max_pixels)

    # 3) data preflight: records checked, every image decoded once, exact token counts, no truncation
    common = dict(processor=processor, variant=d.variant, min_pixels=d.min_pixels, max_pixels=d.max_pixels,
                  max_length=d.max_length, skip_overlong=d.skip_overlong, drop_leaf_unsafe=d.drop_leaf_unsafe,
                  verify_images=d.verify_images, progress=is_main)
    report = preflight(train_records, **common)
    val_report = None
    if tc.train.eval_every_steps is not None:
        val_report = preflight(read_split(dataset_dir / "val.jsonl", tc.data_root), **common)
    if is_main:
        print(report.summary())
        pre = {**report.stats(), "variant": d.variant, "skipped_ids": report.skipped, "dropped_ids": report.dropped}
        if val_report is not None:
            print(val_report.summary().replace("preflight:", "preflight (val):", 1))
            pre["val"] = {**val_report.stats(), "skipped_ids": val_report.skipped, "dropped_ids": val_report.dropped}
        (out_dir / "preflight.json").write_text(json.dumps(pre, indent=2))
    if not report.examples:
        raise ConfigError(f"no training sample left after the preflight ({len(report.skipped)} skipped as over-long, "
                          f"{len(report.dropped)} dropped as leaf_unsafe)")
    if val_report is not None and not val_report.examples:
        raise ConfigError("train.eval_every_steps is set but no val sample is left after the preflight")
    train_ds = SFTDataset(report.examples, processor, d.min_pixels, d.max_pixels)
    val_ds = SFTDataset(val_report.examples, processor, d.min_pixels, d.max_pixels) if val_report else None

    # 4) model + LoRA (vision tower frozen; adapters on the language model, plus lora.modules_to_save)
    t = tc.train
    model = load_model(model_path, dtype=torch.bfloat16 if bf16 else torch.float32,
                       attn_implementation=tc.model.attn_implementation)
    model.config.use_cache = False
    model = apply_lora(model, tc.lora.model_dump())
    if is_main:
        model.print_trainable_parameters()

    # 5) trainer
    world = args.world_size
    steps_per_epoch = math.ceil(len(train_ds) / (int(t.per_device_batch_size) * world * int(t.grad_accum)))
    trainer = _make_trainer_class()(
        model=model,
        args=args,
        train_dataset=train_ds,
        eval_dataset=val_ds,
        data_collator=SFTCollator(pad_token_id=processor.tokenizer.pad_token_id),
        processing_class=processor,
        callbacks=_callbacks(out_dir, t.debug_stop_after_steps, is_main, guard),
        compute_loss_func=answer_token_loss,
        compute_metrics=answer_loss_metric if val_ds is not None else None,
    )
    trainer.remove_callback(PrinterCallback)  # logs go to train_log.jsonl and the bar, not raw dicts
    if is_main:
        total = int(t.max_steps) if t.max_steps is not None else math.ceil(steps_per_epoch * float(t.epochs))
        val_note = (f", val answer loss on {len(val_ds)} samples every {t.eval_every_steps} steps"
                    if val_ds is not None else "")
        print(f"training {len(train_ds)} samples x {t.epochs} epochs on {world} process(es): "
              f"{steps_per_epoch} optimizer steps per epoch, ~{total} steps, bf16={bf16}, "
              f"effective batch {int(t.per_device_batch_size) * world * int(t.grad_accum)}{val_note}")

    # 6) train (resume from the last readable checkpoint, same data order: seeded sampler + skipped batches)
    result = trainer.train(resume_from_checkpoint=last_ckpt)
    stopped_early = t.debug_stop_after_steps is not None and trainer.state.global_step < trainer.state.max_steps

    # 7) save: adapter + processor (a debug stop leaves only its checkpoint, like a killed job), loss curve
    if not stopped_early:
        trainer.save_model(str(out_dir))
        if is_main:
            processor.save_pretrained(str(out_dir))
            guard.on_save()  # the final adapter: the run stands even without a checkpoint
            rows = read_log(out_dir)
            val = [r["val_loss"] for r in rows if row_kind(r) == "val"]
            summary = {"final": True, "step": trainer.state.global_step, "train_loss": result.training_loss,
                       "val_loss_first": val[0] if val else None, "val_loss_last": val[-1] if val else None,
                       "max_steps": trainer.state.max_steps, "max_steps_cfg": t.max_steps,
                       "epochs_cfg": float(t.epochs), "config_hash": config_hash(cfg), "model_path": model_path,
                       "samples": len(train_ds), "val_samples": len(val_ds) if val_ds is not None else 0,
                       "skipped_overlong": len(report.skipped), "dropped_leaf_unsafe": len(report.dropped)}
            with open(out_dir / LOG_FILE, "a", encoding="utf-8") as f:
                f.write(json.dumps(summary) + "\n")
            print(f"adapter and processor saved to {out_dir}")
    if is_main:
        title = f"{d.variant} variant, {len(train_ds)} train / {len(val_ds) if val_ds is not None else 0} val samples"
        if plot_losses(read_log(out_dir), out_dir / "loss.png", title) is not None:
            print(f"loss curve: {out_dir / 'loss.png'}")
    state.wait_for_everyone()
    return 0
