"""What the SFT recipe and GRPO share: precision (and the launcher's agreeing with it), activation
checkpointing, and the launch's engine with the packages it needs.

Both trainers build their ``TrainingArguments`` (``ccot.train.recipe``) or ``GRPOConfig``
(``ccot.train.grpo``) from these, so ``train.bf16: auto`` and ``gradient_checkpointing`` mean the same
in both.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from ccot.config import ConfigError

# The engines a run can be launched under (launch_engine), as the messages name them. One process, torchrun and
# accelerate's DDP share one: their checkpoints are the same (the adapter, torch's optimizer.pt, ...).
ENGINES = {"ddp": "one process or DDP", "fsdp": "FSDP", "zero2": "DeepSpeed ZeRO-2", "zero3": "DeepSpeed ZeRO-3"}


def resolve_bf16(setting: Any) -> bool:
    """``bf16``: ``auto`` = bf16 only where the hardware has it (CUDA with bf16 support); else the boolean given."""
    if setting == "auto":
        import torch

        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return bool(setting)


def checkpointing_args(on: bool) -> dict[str, Any]:
    """Activation checkpointing kwargs under the name this transformers version uses."""
    from transformers import TrainingArguments

    kwargs = {"use_reentrant": False} if on else None  # non-reentrant: works with frozen inputs (LoRA)
    names = {f.name for f in dataclasses.fields(TrainingArguments)}
    prefix = "activation_checkpointing" if "activation_checkpointing" in names else "gradient_checkpointing"
    return {prefix: on, f"{prefix}_kwargs": kwargs}


def agree_launcher_precision(bf16: bool, key: str = "train.bf16") -> str | None:
    """Make the launcher's mixed precision follow ``bf16`` (the resolved ``train.bf16`` / ``grpo.bf16``).

    ``accelerate launch`` passes its config's ``mixed_precision`` as ``ACCELERATE_MIXED_PRECISION``, and
    ``TrainingArguments`` takes it whenever its own ``bf16`` is off: the shipped GPU configs' ``bf16`` would
    autocast every forward in bf16 on hardware where ``train.bf16: auto`` resolved to float32 (a CPU, a V100),
    while the run reports ``bf16=False`` (on CPU that moved the step-0 val loss by 2.6e-4 relative). ccot's
    key decides: a launcher's ``bf16`` with ``bf16`` off is replaced by ``no`` here, before the
    ``TrainingArguments`` read it; a launcher's ``no`` with ``bf16`` on needs nothing (``bf16=True`` wins).

    Returns:
        str | None: the note to print when the launcher's setting was replaced.

    Raises:
        ConfigError: the launcher asks for fp16 or fp8, which ccot does not train in.
    """
    launched = os.environ.get("ACCELERATE_MIXED_PRECISION", "no").lower()
    if launched not in ("no", "bf16"):
        raise ConfigError(f"the accelerate config sets mixed_precision: {launched}; ccot trains in bf16 or float32 only "
                          f"({key}): set mixed_precision to bf16 or no")
    if launched == "bf16" and not bf16:
        os.environ["ACCELERATE_MIXED_PRECISION"] = "no"
        return (f"note: the accelerate config's mixed_precision: bf16 is not used: {key} resolves to false "
                "(no bf16 on this hardware, or set so), so the run trains in float32; "
                "`ccot launch-config NAME device=cpu` writes a config without it")
    return None


def launch_engine() -> str:
    """The engine of this launch, a key of :data:`ENGINES`, from the variables ``accelerate launch`` sets for its
    processes (``ACCELERATE_USE_DEEPSPEED`` and the DeepSpeed JSON's ZeRO stage, ``ACCELERATE_USE_FSDP``);
    ``ddp`` for one process, torchrun and accelerate's DDP. Read before any process group exists."""
    def flag(name: str) -> bool:
        return os.environ.get(name, "false").strip().lower() in ("1", "true", "yes")

    if flag("ACCELERATE_USE_DEEPSPEED"):
        stage = None
        ds_file = os.environ.get("ACCELERATE_DEEPSPEED_CONFIG_FILE")
        if ds_file and Path(ds_file).is_file():
            try:
                stage = json.loads(Path(ds_file).read_text(encoding="utf-8")).get("zero_optimization", {}).get("stage")
            except ValueError:  # DeepSpeed also reads HJSON; the stage then stays unknown
                pass
        if stage is None:  # a YAML's own zero_stage (no JSON)
            env = os.environ.get("ACCELERATE_DEEPSPEED_ZERO_STAGE", "")
            stage = env if env.isdigit() else "?"
        return f"zero{stage}"
    if flag("ACCELERATE_USE_FSDP"):
        return "fsdp"
    return "ddp"


def require_launch_extras(command: str, tensorboard: str | bool = "auto") -> None:
    """A DeepSpeed launch (:func:`launch_engine`) without deepspeed, or ``train.tensorboard=true`` without
    tensorboard, is a user error naming the extra, raised before the stage writes anything.

    Raises:
        ConfigError: the package is not installed.
    """
    from ccot.extras import require

    engine = launch_engine()
    if engine.startswith("zero"):
        require("deepspeed", f"{command} under a DeepSpeed launch config ({ENGINES.get(engine, engine)})")
        import torch

        if not torch.cuda.is_available():
            skip_deepspeed_shm_build()
    if tensorboard is True:
        require("tensorboard", f"{command} train.tensorboard=true")


def skip_deepspeed_shm_build() -> None:
    """Keep DeepSpeed on CPU processes from compiling its shared-memory all-reduce.

    DeepSpeed's CPU accelerator JIT-compiles ``deepspeed_shm_comm`` when its backend starts, the first time on a
    machine (40-70 s on 2 cores, cached in ``~/.cache/torch_extensions``); without it the collectives go through
    gloo, which ZeRO uses anyway for training. ccot's CPU launches are smoke runs of the tiny model (the test suite
    among them), where the compile would cost more than the whole run. ``deepspeed.ops.__compatible_ops__`` is the
    dict DeepSpeed's ``build_shm_op`` consults; an op marked incompatible there is not built."""
    import deepspeed.ops

    deepspeed.ops.__compatible_ops__["deepspeed_shm_comm"] = False
