"""Generation: records -> ``generations.jsonl`` (``{"id", "text"}`` per line), resumable.

Backends:

- ``hf`` (default): transformers ``generate`` with greedy decoding, batched, left-padded. The model
  is a fine-tuned LoRA adapter over its base, a merged model, or any HF image-text-to-text model
  id/path used zero-shot. Loading goes through ``ccot.model.loading.load_for_inference``, the one
  loading path train, merge and the tiny model share. Qwen-family prompts are built with ``ccot.model.processing.prompt_inputs``
  (the trainer's pixel budget and template); other families through the processor's own
  ``apply_chat_template``.
- ``vllm``: optional, import-guarded; greedy. vLLM is not a ccot dependency.

``structured=True`` constrains decoding to the JSON schema of the variant's target
(``ccot.labels.schema.json_schema(variant)``), in both backends: vLLM through its structured
outputs, the HF backend through xgrammar (the engine behind vLLM's structured outputs) as a
``LogitsProcessor`` over the model's vocabulary, compact JSON (separators ``,`` and ``:``, no
whitespace), the schema's key order, and ``<|im_end|>`` allowed only once the object is complete.
The schema bounds every string, list and number, so a constrained answer always ends, and ends
schema-valid; only a ``max_new_tokens`` shorter than what the model writes cuts it off (then it
counts as a parse failure, like any other).

Each batch's texts are appended to the output file as soon as they are decoded; a rerun skips the
ids already present, so an interrupted run resumes where it stopped.

Model families (``configs/eval/family/*.yaml``) adapt the prompt where a model needs it: a
``system_role: false`` family gets the system text prepended to the user turn, ``max_images`` keeps
only the most recent images, ``extra_instruction`` is appended to the task prompt, and
``messages_hook`` names a ``module:function(messages, record, variant) -> messages`` for anything else.
"""

from __future__ import annotations

import importlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ccot.inference.generations import append_generations, read_generations
from ccot.labels.prompt import messages_for_variant

log = logging.getLogger(__name__)
Messages = list[dict[str, Any]]


# ----------------------------------------------------------------------------------------------
# Prompts per model family


def _resolve(dotpath: str) -> Callable:
    module, func = dotpath.split(":")
    return getattr(importlib.import_module(module), func)


def adapt_messages(messages: Messages, family: dict[str, Any], record: dict[str, Any] | None = None,
                   variant: str = "full") -> Messages:
    """Apply a model family's prompt adaptations (see module docstring). Qwen: unchanged."""
    msgs = json.loads(json.dumps(messages))  # deep copy
    max_images = family.get("max_images")
    if max_images is not None:
        for m in msgs:
            if m["role"] != "user":
                continue
            idx = [i for i, it in enumerate(m["content"]) if it.get("type") == "image"]
            drop = set(idx[: max(0, len(idx) - int(max_images))])
            m["content"] = [it for i, it in enumerate(m["content"]) if i not in drop]
    extra = family.get("extra_instruction")
    if extra:
        user = next(m for m in msgs if m["role"] == "user")
        user["content"][-1] = {"type": "text", "text": user["content"][-1]["text"] + "\n" + str(extra)}
    if not family.get("system_role", True):
        system = [m for m in msgs if m["role"] == "system"]
        msgs = [m for m in msgs if m["role"] != "system"]
        if system:
            sys_text = "\n".join(it["text"] for m in system for it in m["content"] if it.get("type") == "text")
            user = next(m for m in msgs if m["role"] == "user")
            user["content"].insert(0, {"type": "text", "text": sys_text + "\n"})
    hook = family.get("messages_hook")
    if hook:
        msgs = _resolve(hook)(msgs, record, variant)
    return msgs


def prompt_messages(record: dict[str, Any], variant: str, family: dict[str, Any]) -> Messages:
    """The generation prompt of a record for ``variant``, adapted to the model family."""
    return adapt_messages(messages_for_variant(record, variant, with_answer=False), family, record, variant)


def prompt_digests(records: Sequence[dict[str, Any]], variant: str, family: dict[str, Any]) -> dict[str, str]:
    """``{id: sha256[:16]}`` of each record's generation prompt: its messages and the size in bytes of
    every image file it shows (a rebuilt image changes it; a moved or re-timestamped one does not)."""
    import hashlib

    out = {}
    for rec in records:
        msgs = prompt_messages(rec, variant, family)
        sizes = []
        for m in msgs:
            for it in m["content"]:
                if it.get("type") == "image":
                    try:
                        sizes.append(Path(it["image"]).stat().st_size)
                    except OSError:
                        sizes.append(None)
        blob = json.dumps([msgs, sizes], sort_keys=True, separators=(",", ":"), default=str)
        out[str(rec["id"])] = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return out


# ----------------------------------------------------------------------------------------------
# HF backend


def load_model(model: str | None, adapter: str | None = None, dtype: str = "auto", device: str = "auto",
               trust_remote_code: bool = False):
    """``(model, processor)`` for inference: a base/merged/zero-shot model, optionally with a LoRA adapter.

    The one loading path (:func:`ccot.model.loading.load_for_inference`, as train, merge and the tiny
    model use); ``device="auto"`` is CUDA when available, else CPU.
    """
    from ccot.model.loading import load_for_inference

    if model is None and adapter is None:
        raise ValueError("set model_path=ID_OR_PATH, adapter=DIR, or generations=FILE (scoring only)")
    return load_for_inference(model, adapter_dir=adapter, dtype=dtype, device=None if device == "auto" else device,
                              trust_remote_code=trust_remote_code)


def _batch_inputs(processor, batch: Sequence[Messages], family: dict[str, Any], min_pixels, max_pixels):
    if family.get("name", "qwen") == "qwen":
        try:
            from ccot.model.processing import prompt_inputs
        except ImportError:
            prompt_inputs = None
        if prompt_inputs is not None:
            return prompt_inputs(processor, batch, min_pixels, max_pixels)
    # Generic path: the processor's own chat template loads the images from their paths.
    tok = getattr(processor, "tokenizer", processor)
    old = getattr(tok, "padding_side", None)
    tok.padding_side = "left"
    try:
        fixed = [[{**m, "content": [({"type": "image", "path": it["image"]} if it.get("type") == "image" else it)
                                    for it in m["content"]]} for m in msgs] for msgs in batch]
        pkw = {"padding": True, "padding_side": "left", **dict(family.get("processor_kwargs") or {})}
        try:  # transformers >= 5 takes the processor's own kwargs in processor_kwargs
            return processor.apply_chat_template(fixed, add_generation_prompt=True, tokenize=True, return_dict=True,
                                                 return_tensors="pt", processor_kwargs=pkw)
        except TypeError:
            return processor.apply_chat_template(fixed, add_generation_prompt=True, tokenize=True, return_dict=True,
                                                 return_tensors="pt", **pkw)
    finally:
        if old is not None:
            tok.padding_side = old


def json_schema_grammar(tokenizer, vocab_size: int, variant: str):
    """xgrammar's compiled grammar of the variant's target schema over ``tokenizer``'s vocabulary.

    Args:
        tokenizer: the model's (fast) tokenizer.
        vocab_size: rows of the model's output layer (may exceed ``len(tokenizer)``: padding).
        variant: ``full`` | ``wo_cot`` | ``wo_cf`` | ``wo_meta``.

    Returns:
        xgrammar.CompiledGrammar: compact JSON (``,`` / ``:``, no whitespace, as the training
        answers are written), keys in schema order; the end-of-turn token ends it.
    """
    import xgrammar as xgr

    from ccot.labels.schema import json_schema

    stop = [i for i in {tokenizer.eos_token_id, tokenizer.convert_tokens_to_ids("<|im_end|>")}
            if isinstance(i, int) and i >= 0]
    info = xgr.TokenizerInfo.from_huggingface(tokenizer, vocab_size=int(vocab_size), stop_token_ids=stop)
    return xgr.GrammarCompiler(info).compile_json_schema(json.dumps(json_schema(variant)), any_whitespace=False,
                                                         separators=(",", ":"))


def _output_vocab_size(net) -> int:
    emb = net.get_output_embeddings()
    if emb is not None:
        return int(emb.weight.shape[0])
    return int(net.config.get_text_config().vocab_size)


def _without_unreadable(chunk: list[dict[str, Any]], batch: list[Messages],
                        errors: dict[str, str]) -> tuple[list[dict[str, Any]], list[Messages]]:
    """The records of a batch whose images all open (headers read, nothing decoded); the others are
    recorded in ``errors`` and logged. A truncated file the header check misses fails in the
    processor and then stops the run with its name (train's preflight decodes every image)."""
    from ccot.data.images import jpeg_problem
    from ccot.model.processing import ImageLoadError, image_sizes
    from ccot.prompts import image_paths

    keep = []
    for k, (rec, msgs) in enumerate(zip(chunk, batch, strict=True)):
        problem = None
        for path in image_paths(msgs):
            what = jpeg_problem(path) if str(path).lower().endswith((".jpg", ".jpeg")) else None
            if what is not None:
                problem = (path, what)
                break
        if problem is None:
            try:
                image_sizes(msgs)  # opens every header: a missing or non-image file fails here
            except ImageLoadError as exc:
                problem = (None, str(exc))
        if problem is None:
            keep.append(k)
            continue
        path, what = problem
        errors[str(rec["id"])] = f"image {path}: {what}" if path is not None else what
        log.warning("record %s: %s; counted as a generation error, the other records go on", rec["id"], errors[str(rec["id"])])
    return [chunk[k] for k in keep], [batch[k] for k in keep]


def prompt_batches(todo: Sequence[dict[str, Any]], batch_size: int, variant: str, family: dict[str, Any],
                   errors: dict[str, str] | None):
    """``(start, records, their prompts)`` of each batch of ``todo``; with ``errors``, the records whose
    images cannot be read are left out of their batch and recorded there (a batch of none is skipped)."""
    for start in range(0, len(todo), batch_size):
        chunk = list(todo[start: start + batch_size])
        batch = [prompt_messages(r, variant, family) for r in chunk]
        if errors is not None:
            chunk, batch = _without_unreadable(chunk, batch, errors)
            if not chunk:
                continue
        yield start, chunk, batch


def generate_hf(records: Sequence[dict[str, Any]], out_path: str | Path, *, model: str | None, adapter: str | None = None,
                variant: str = "full", family: dict[str, Any] | None = None, batch_size: int = 4,
                max_new_tokens: int = 1024, min_pixels: int | None = None, max_pixels: int | None = None,
                dtype: str = "auto", device: str = "auto", loaded: tuple | Callable[[], tuple] | None = None,
                structured: bool = False, errors: dict[str, str] | None = None) -> dict[str, str]:
    """Greedy generation for every record not yet in ``out_path``; returns all ``{id: text}``.

    Args:
        loaded: an already loaded ``(model, processor)`` pair (tests, notebooks), or a function returning
            it (``SharedModel.get``: called only when there is something to generate); else loaded here.
        structured: constrain decoding to the variant's JSON schema (xgrammar, see the module doc).
        errors: filled with ``{id: message}`` of the records whose images cannot be read (missing,
            truncated, corrupt): they get no generation (nothing written, so a resumed run tries
            them again) and the others go on. None: such a record stops the run.
    """
    import torch

    family = dict(family or {"name": "qwen"})
    done = read_generations(out_path)
    todo = [r for r in records if r["id"] not in done]
    log.info("generation: %d records, %d already in %s, %d to go", len(records), len(done), out_path, len(todo))
    if not todo:
        return done
    if callable(loaded):
        loaded = loaded()
    net, processor = loaded if loaded is not None else load_model(
        model, adapter, dtype, device, bool(family.get("trust_remote_code", False)))
    tok = getattr(processor, "tokenizer", processor)
    pad_id = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
    grammar = json_schema_grammar(tok, _output_vocab_size(net), variant) if structured else None
    t0 = time.time()
    for start, chunk, batch in prompt_batches(todo, int(batch_size), variant, family, errors):
        inputs = _batch_inputs(processor, batch, family, min_pixels, max_pixels)
        inputs = inputs.to(net.device)
        extra: dict[str, Any] = {}
        if grammar is not None:
            from xgrammar.contrib.hf import LogitsProcessor

            extra["logits_processor"] = [LogitsProcessor(grammar)]  # one per generate call (it keeps matcher state)
        with torch.inference_mode():
            out = net.generate(**inputs, max_new_tokens=int(max_new_tokens), do_sample=False, num_beams=1,
                               pad_token_id=pad_id, **extra)
        new = out[:, inputs["input_ids"].shape[1]:]
        texts = tok.batch_decode(new, skip_special_tokens=True)
        rows = [{"id": r["id"], "text": t} for r, t in zip(chunk, texts, strict=True)]
        append_generations(out_path, rows)
        done.update({row["id"]: row["text"] for row in rows})
        log.info("generated %d/%d (%.1f s)", start + len(chunk), len(todo), time.time() - t0)
    return done


# ----------------------------------------------------------------------------------------------
# vLLM backend (optional)


# ccot's dtype names -> vLLM's. "auto" is bfloat16, the dtype Qwen2.5-VL is trained and published in:
# vLLM's own "auto" follows the checkpoint and serves a float32 one in float16, which is not what was trained.
_VLLM_DTYPES = {"auto": "bfloat16", "bf16": "bfloat16", "bfloat16": "bfloat16", "fp16": "float16",
                "float16": "float16", "fp32": "float32", "float32": "float32"}


def vllm_dtype(dtype: str | None) -> str:
    """The ``dtype=`` vLLM is given: ``auto`` (ccot's default) -> ``bfloat16``; ``bf16`` / ``fp16`` / ``fp32`` spelt out.

    Raises:
        ValueError: an unknown name.
    """
    key = "auto" if dtype is None else str(dtype)
    if key not in _VLLM_DTYPES:
        raise ValueError(f"unknown dtype {dtype!r} for vLLM; expected one of {sorted(_VLLM_DTYPES)}")
    return _VLLM_DTYPES[key]


def vllm_messages(messages: Messages) -> Messages:
    """ccot's chat messages in vLLM's ``LLM.chat`` form: each image as an absolute ``file://`` URL."""
    out = []
    for m in messages:
        content = []
        for it in m["content"]:
            if it.get("type") == "image":
                content.append({"type": "image_url", "image_url": {"url": "file://" + str(Path(it["image"]).resolve())}})
            else:
                content.append(it)
        out.append({"role": m["role"], "content": content})
    return out


def vllm_sampling(max_new_tokens: int, structured_schema: dict[str, Any] | None):
    """Greedy ``SamplingParams``, constrained to ``structured_schema`` (a JSON schema) when given."""
    from vllm import SamplingParams

    kwargs: dict[str, Any] = {"temperature": 0.0, "max_tokens": int(max_new_tokens)}
    if structured_schema is not None:
        try:  # vLLM >= 0.11
            from vllm.sampling_params import StructuredOutputsParams

            kwargs["structured_outputs"] = StructuredOutputsParams(json=structured_schema)
        except ImportError:  # older vLLM
            from vllm.sampling_params import GuidedDecodingParams

            kwargs["guided_decoding"] = GuidedDecodingParams(json=structured_schema)
    return SamplingParams(**kwargs)


def generate_vllm(records: Sequence[dict[str, Any]], out_path: str | Path, *, model: str | None, adapter: str | None = None,
                  variant: str = "full", family: dict[str, Any] | None = None, batch_size: int = 64,
                  max_new_tokens: int = 1024, structured: bool = False, max_model_len: int = 32768,
                  gpu_memory_utilization: float = 0.9, tensor_parallel_size: int = 1,
                  min_pixels: int | None = None, max_pixels: int | None = None, dtype: str = "auto",
                  errors: dict[str, str] | None = None) -> dict[str, str]:
    """Greedy generation with vLLM (``structured=True``: JSON-schema constrained decoding); ``errors``
    as for :func:`generate_hf`.

    ``dtype`` is always given to vLLM (:func:`vllm_dtype`: ``auto`` = bfloat16); ``adapter`` is served as a
    LoRA request on its base model, so no merge is needed.
    """
    from ccot.extras import require

    require("vllm", "backend=vllm")  # a user error naming ccot[vllm]; backend=hf needs no extra
    from vllm import LLM

    from ccot.labels.schema import json_schema

    family = dict(family or {"name": "qwen"})
    done = read_generations(out_path)
    todo = [r for r in records if r["id"] not in done]
    if not todo:
        return done
    if model is None:
        if adapter is None:
            raise ValueError("backend=vllm needs model_path= (a merged model, or the base with adapter=)")
        from ccot.model.loading import base_model_of_adapter

        model = base_model_of_adapter(adapter)
    n_images = max(len([it for m in prompt_messages(r, variant, family) for it in m["content"] if it.get("type") == "image"])
                   for r in todo[:1])
    llm_kwargs: dict[str, Any] = {
        "model": model, "max_model_len": int(max_model_len), "gpu_memory_utilization": float(gpu_memory_utilization),
        "tensor_parallel_size": int(tensor_parallel_size), "limit_mm_per_prompt": {"image": max(1, n_images)},
        "allowed_local_media_path": "/", "seed": 0, "trust_remote_code": bool(family.get("trust_remote_code", False)),
        "dtype": vllm_dtype(dtype),
    }
    if min_pixels is not None and max_pixels is not None:
        llm_kwargs["mm_processor_kwargs"] = {"min_pixels": int(min_pixels), "max_pixels": int(max_pixels)}
    lora_request = None
    if adapter:
        from vllm.lora.request import LoRARequest

        llm_kwargs["enable_lora"] = True
        llm_kwargs["max_lora_rank"] = 64
        lora_request = LoRARequest("ccot_adapter", 1, str(adapter))
    llm = LLM(**llm_kwargs)
    params = vllm_sampling(max_new_tokens, json_schema(variant) if structured else None)
    for _start, chunk, batch in prompt_batches(todo, int(batch_size), variant, family, errors):
        convs = [vllm_messages(m) for m in batch]
        outs = llm.chat(convs, params, lora_request=lora_request, use_tqdm=False)
        rows = [{"id": r["id"], "text": o.outputs[0].text} for r, o in zip(chunk, outs, strict=True)]
        append_generations(out_path, rows)
        done.update({row["id"]: row["text"] for row in rows})
    return done
