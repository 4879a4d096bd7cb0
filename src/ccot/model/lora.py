"""LoRA wiring for Qwen2.5-VL, in one visible function: :func:`apply_lora`.

Only the language model's linear layers get adapters (the vision tower has ``gate_proj`` /
``up_proj`` / ``down_proj`` too, so plain names would also wrap it); the vision tower stays frozen.
``lora.modules_to_save`` (peft's option of the same name) trains whole language-model modules next
to the adapters, e.g. ``[embed_tokens, lm_head]`` in the tiny recipe (``configs/lora/tiny.yaml``);
the paper's recipe leaves it empty. ``lora.train_merger=true`` adds the vision-language merger.
Every value of the ``lora`` config is used as given: ``dropout: 0.0`` means no dropout.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from typing import Any

log = logging.getLogger(__name__)

LANGUAGE_MODEL_LINEARS: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
# Whole modules that may be trained next to the adapters (peft ``modules_to_save``); none is in the vision tower.
SAVABLE_MODULES: tuple[str, ...] = ("embed_tokens", "lm_head")


def language_model_target_regex(modules: Sequence[str]) -> str:
    """Regex (PEFT full-match) selecting ``modules`` inside the language model only.

    Matches e.g. ``model.language_model.layers.3.self_attn.q_proj`` and never
    ``model.visual.blocks.0.mlp.gate_proj``.
    """
    names = "|".join(re.escape(m) for m in modules)
    return rf".*\blanguage_model\.layers\.\d+\.(?:self_attn|mlp)\.(?:{names})"


def lora_config_from(cfg: Mapping[str, Any]):
    """The ``peft.LoraConfig`` of a ``lora`` config group (r, alpha, dropout, targets, merger).

    Args:
        cfg: the ``lora`` config: ``r``, ``alpha``, ``dropout``, ``target_modules``, ``bias``,
            ``modules_to_save`` (names from :data:`SAVABLE_MODULES`), ``train_merger``.
    """
    from peft import LoraConfig

    if cfg["dropout"] is None or not 0.0 <= float(cfg["dropout"]) < 1.0:
        raise ValueError(f"lora.dropout must be in [0, 1), got {cfg['dropout']!r}")
    if int(cfg["r"]) <= 0:
        raise ValueError(f"lora.r must be positive, got {cfg['r']!r}")
    modules = list(cfg["target_modules"])
    unknown = sorted(set(modules) - set(LANGUAGE_MODEL_LINEARS))
    if unknown:
        raise ValueError(f"lora.target_modules {unknown} are not language-model linears {list(LANGUAGE_MODEL_LINEARS)}")
    to_save = list(cfg.get("modules_to_save") or [])
    unknown = sorted(set(to_save) - set(SAVABLE_MODULES))
    if unknown:
        raise ValueError(f"lora.modules_to_save {unknown} are not among {list(SAVABLE_MODULES)}")
    if bool(cfg.get("train_merger", False)):
        to_save.append("merger")
    return LoraConfig(
        r=int(cfg["r"]),
        lora_alpha=float(cfg["alpha"]),
        lora_dropout=float(cfg["dropout"]),  # used exactly: 0.0 stays 0.0
        target_modules=language_model_target_regex(modules),
        bias=str(cfg.get("bias", "none")),
        modules_to_save=to_save or None,
        task_type="CAUSAL_LM",
    )


def apply_lora(model, cfg: Mapping[str, Any]):
    """Freeze ``model``, add LoRA adapters to its language model and return the ``PeftModel``.

    Steps: (1) freeze every base parameter, including the vision tower; (2) wrap the language
    model's ``target_modules`` with LoRA (``r``, ``alpha``, ``dropout`` exactly as configured);
    (3) make the ``modules_to_save`` (and, with ``train_merger``, the vision merger) fully
    trainable; (4) check that nothing under ``visual`` but the merger trains and log the
    trainable parameter count.

    Args:
        model: a ``Qwen2_5_VLForConditionalGeneration``.
        cfg: the ``lora`` config group (see :func:`lora_config_from`).

    Returns:
        peft.PeftModel: the wrapped model; only adapter (and merger) parameters require grad.

    Raises:
        RuntimeError: an adapter landed in the vision tower, or nothing was wrapped.
    """
    from peft import get_peft_model

    for p in model.parameters():
        p.requires_grad_(False)
    peft_model = get_peft_model(model, lora_config_from(cfg))

    wrapped = [n for n, m in peft_model.named_modules() if hasattr(m, "lora_A") and len(m.lora_A) > 0]
    if not wrapped:
        raise RuntimeError("LoRA wrapped no module: check lora.target_modules against the model's layer names")
    in_vision = [n for n in wrapped if ".visual." in f".{n}."]
    if in_vision:
        raise RuntimeError(f"LoRA adapters landed in the vision tower: {in_vision[:3]} ...")
    vision_trained = [n for n, p in peft_model.named_parameters()
                      if p.requires_grad and ".visual." in f".{n}." and ".merger." not in f".{n}."]
    if vision_trained:
        raise RuntimeError(f"vision-tower parameters would train: {vision_trained[:3]} ...")

    trainable = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in peft_model.parameters())
    saved = list(cfg.get("modules_to_save") or []) + (["vision merger"] if cfg.get("train_merger") else [])
    log.info(
        "LoRA r=%s alpha=%s dropout=%s on %d language-model modules%s: %d trainable / %d parameters (%.3f%%)",
        cfg["r"], cfg["alpha"], cfg["dropout"], len(wrapped),
        f" + {', '.join(saved)} in full" if saved else "",
        trainable, total, 100.0 * trainable / max(total, 1),
    )
    return peft_model
