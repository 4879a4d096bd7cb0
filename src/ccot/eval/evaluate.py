"""``ccot eval``: generate with a model and score, or score an existing generations file.

Generate and score::

    ccot eval dataset=DIR split=val adapter=outputs/train/full/adapter out_dir=OUT
    ccot eval dataset=DIR model_path=Qwen/Qwen2.5-VL-7B-Instruct out_dir=OUT     # zero-shot
    ccot eval dataset=DIR model_path=llava-hf/llava-1.5-7b-hf eval/family@family=llava out_dir=OUT
    ccot eval dataset=DIR adapter=outputs/train/full/adapter structured=true out_dir=OUT    # JSON-schema decoding
    ccot eval dataset=DIR model_path=MERGED backend=vllm structured=true out_dir=OUT
    ccot eval dataset=DIR adapter=... out_dir=OUT teacher_forcing=true     # + stage-wise teacher forcing

Across processes (each rank generates its share, rank 0 merges and scores; ``ccot.eval.ranks``)::

    ccot launch-config ddp_8gpu out_dir=launch
    accelerate launch --config_file launch/ddp_8gpu.yaml -m ccot.cli eval dataset=DIR adapter=RUN out_dir=OUT

Score only (no model is loaded)::

    ccot eval dataset=DIR generations=OUT/generations.jsonl [eval/metrics=vad]

Writes ``OUT/generations.jsonl`` (resumable; ``generations.jsonl.stamp.json`` says which model,
adapter, variant and settings wrote it, and a resume under another stamp is refused),
``OUT/per_sample.jsonl`` (every field, every metric of every record, full precision),
``OUT/summary.json`` (positive / negative / mixed and the groups, each number with its 95 %
interval, the protocol card), ``OUT/scene_stats.json`` (the per-scenario sums behind the intervals)
and prints a compact table.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ccot.config import ConfigError, config_hash, validate_command_config
from ccot.config_models import EvalConfig
from ccot.eval.io import load_records, write_json
from ccot.eval.ranks import EvalRanks, claim_with_shards, generate_across_ranks
from ccot.eval.report import format_consistency, format_summary, metrics_cfg_of, score_and_write, seeds_of
from ccot.inference.generations import (
    changed_prompts,
    generation_stamp,
    read_generations_file,
    read_stamp,
    shard_paths,
    stamp_path,
)
from ccot.inference.settings import GenerationSettings, SharedModel, inference_from_stamp
from ccot.outputs import Replacement, main_process_lock
from ccot.scoring.protocol import resolve_metrics
from ccot.scoring.reward import load_reward_weights

log = logging.getLogger(__name__)

# What `ccot eval` writes in out_dir: what overwrite=true moves aside and puts back on failure.
EVAL_OUTPUTS = ["generations.jsonl", "generations.jsonl" + ".stamp.json", "per_sample.jsonl", "summary.json",
                "scene_stats.json", "teacher_forcing", "consistency"]


def _out_dir_of(ec: EvalConfig) -> Path | None:
    if ec.out_dir:
        return Path(ec.out_dir)
    if ec.generations:
        return Path(ec.generations).parent
    return None


def trained_variant(adapter: str | Path | None) -> tuple[str | None, Path | None]:
    """The variant an adapter was trained on: ``data.variant`` of its run's ``config.yaml`` (in the adapter
    folder, or beside a ``checkpoint-N`` folder in the run folder above it), and that file; ``(None, None)``
    when there is none (an adapter not written by ``ccot train`` / ``ccot grpo``)."""
    if adapter is None:
        return None, None
    folder = Path(adapter).expanduser()
    for candidate in (folder / "config.yaml", folder.parent / "config.yaml"):
        if candidate.is_file() and (candidate.parent == folder or folder.name.startswith("checkpoint-")):
            variant = OmegaConf.select(OmegaConf.load(candidate), "data.variant", default=None)
            return (None if variant is None else str(variant)), candidate
    return None, None


def resolve_variant(ec: EvalConfig) -> tuple[EvalConfig, dict[str, Any]]:
    """The variant a run evaluates: ``variant=`` when given, else the adapter's (:func:`trained_variant`),
    else the stamp of ``generations=FILE``, else ``full``; returns the config with it set and where it came from.

    Raises:
        ConfigError: ``variant=`` differs from the adapter's and ``variant_mismatch`` is not ``allow``.
    """
    trained, source = trained_variant(ec.adapter)
    info: dict[str, Any] = {"adapter_variant": trained}
    if ec.variant is not None:
        variant, info["source"] = ec.variant, "variant="
        if trained is not None and trained != variant:
            if ec.variant_mismatch != "allow":
                raise ConfigError(f"ccot eval: variant={variant} but adapter={ec.adapter} was trained on variant {trained} "
                                  f"({source}: data.variant); its answers would be prompted and scored as {variant}. Drop "
                                  f"variant= to evaluate {trained}, or pass variant_mismatch=allow to evaluate it as "
                                  f"{variant} anyway (the protocol card then says so)")
            info["mismatch"] = {"adapter_variant": trained, "evaluated": variant, "allowed_by": "variant_mismatch=allow"}
    elif trained is not None:
        variant, info["source"] = trained, str(source)
    else:
        stamped = (read_stamp(Path(ec.generations)) or {}).get("variant") if ec.generations else None
        variant, info["source"] = (stamped, f"{ec.generations} stamp") if stamped else ("full", "default")
    info["variant"] = variant
    return ec.model_copy(update={"variant": variant}), info


def run(cfg: DictConfig) -> int:
    """Generate with a model (model_path=, adapter=) and score, or score generations=FILE.

    Generate and score: ``ccot eval dataset=DIR adapter=RUN out_dir=OUT`` (``model_path=ID`` for a
    base, merged or zero-shot model; ``structured=true`` for JSON-schema decoding; ``backend=vllm``;
    ``teacher_forcing=true`` and ``consistency.intervention=true`` add the probes, sharing the one
    loaded model). Score only, no model loaded: ``ccot eval dataset=DIR generations=FILE``. The answer
    format is the adapter's variant (its run's ``config.yaml``), else the generations' stamp's, else ``full``;
    a ``variant=`` that contradicts the adapter is refused unless ``variant_mismatch=allow``. Writes
    ``generations.jsonl`` (resumable, stamped), ``per_sample.jsonl``, ``summary.json`` (every number
    with its 95 % interval and the protocol card) and ``scene_stats.json``, and prints the table.
    Under ``accelerate launch`` / ``torchrun`` the ranks split the generation and rank 0 merges and
    scores (``ccot launch-config ddp_8gpu out_dir=launch``, then ``accelerate launch --config_file
    launch/ddp_8gpu.yaml -m ccot.cli eval ...``; :mod:`ccot.eval.ranks`).
    """
    ec = validate_command_config(cfg, EvalConfig)  # the one validated config every step below reads
    ec, variant_info = resolve_variant(ec)  # before any work: a wrong variant= is refused here
    ranks = EvalRanks.from_env()  # under accelerate launch / torchrun: the ranks split the generation (eval/ranks.py)
    ranks.check_supported(ec)
    if ec.backend == "vllm" and not ec.generations:
        from ccot.extras import require

        require("vllm", "ccot eval backend=vllm")  # before out_dir is touched (no lock, no stamp)
    out = _out_dir_of(ec)
    if out is None:
        return _evaluate(cfg, ec, variant_info, ranks)
    with contextlib.ExitStack() as held:
        # rank 0 alone locks the folder (a second eval into it fails at once, naming the first); the others wait
        replacement, found = ranks.main_first(lambda: _claim_folder(out, ec, held)) or (None, None)
        try:
            result = _evaluate(cfg, ec, variant_info, ranks)
        except BaseException:
            if replacement is not None:
                replacement.restore()
                print(f"eval failed: the previous outputs of {out} were put back", file=sys.stderr)
            elif found is not None:
                found.undo()
            raise
        if replacement is not None:
            replacement.commit()
        return result


class _AsFound:
    """What ``out`` held before the run, so a run that fails before its first answer leaves it so: the
    stamp it wrote and an empty generations file are removed, and a folder it made (now empty) too."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.existed = self.out.is_dir()
        self.entries = {p.name for p in self.out.iterdir()} if self.existed else set()

    def undo(self) -> None:
        gens = self.out / "generations.jsonl"
        if gens.name not in self.entries and gens.is_file() and not gens.read_bytes().strip():
            gens.unlink()
        stamp = stamp_path(gens)
        if stamp.name not in self.entries and stamp.is_file() and not gens.exists():
            stamp.unlink()  # no answer was written under it: the run never started
        if not self.existed and self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()


def _claim_folder(out: Path, ec: EvalConfig, held: contextlib.ExitStack) -> tuple[Replacement | None, _AsFound]:
    """Take ``out``'s lock (held until ``held`` closes); with ``overwrite=true`` set the old outputs aside; and
    what ``out`` held before the run (:class:`_AsFound`)."""
    held.enter_context(main_process_lock(out, "eval"))
    owned = EVAL_OUTPUTS + [n for p in shard_paths(out / "generations.jsonl") for n in (p.name, stamp_path(p).name)]
    if ec.overwrite and not ec.generations and out.is_dir() and any((out / n).exists() for n in owned):
        replacement = Replacement(out, owned, "eval")
        print(f"overwrite: the previous outputs of {out} are kept in {replacement.aside} until this run finishes")
        return replacement, _AsFound(out)
    return None, _AsFound(out)


def _unmatched_ids(generations: dict[str, Any], records: list[dict[str, Any]], where: Path) -> None:
    """The note on the ids of ``where`` that match no record (how many, the first few); refuses a file none of
    whose ids matches (answers of another dataset or split)."""
    known = {r["id"] for r in records}
    stray = [g for g in generations if g not in known]
    if not stray:
        return
    first = ", ".join(map(str, stray[:5]))
    if len(stray) == len(generations) and records:
        raise ConfigError(f"{where}: none of its {len(stray)} ids matches a record of the dataset (first: {first}; the "
                          f"records' ids look like {records[0]['id']}): answers of another dataset or split? Pass the "
                          "dataset= and split= they were generated for")
    note = (f"{len(stray)} of the {len(generations)} ids in {where} match no record of the {len(records)} scored and "
            f"were ignored (first: {first})")
    print(f"ccot eval: {note}", file=sys.stderr)


def _missing_check(ec: EvalConfig, records: list[dict[str, Any]], generations: dict[str, str], where: Path,
                   unreadable: dict[str, str] | None = None) -> None:
    missing = [r["id"] for r in records if r["id"] not in generations and r["id"] not in (unreadable or {})]
    if missing and ec.missing == "error":
        raise ConfigError(f"{where}: {len(missing)} of {len(records)} records have no generation (first: "
                          f"{', '.join(map(str, missing[:10]))}); finish the run (ccot eval resumes) or pass missing=count "
                          "to score them as unparseable")
    if missing:
        print(f"ccot eval: N={len(records)}, {len(missing)} missing: {len(missing)} records have no generation in {where} "
              "and count as unparseable answers")


def _read_generations(ec: EvalConfig, records: list[dict[str, Any]], variant: str,
                      errors: dict[str, str]) -> tuple[dict[str, str], dict | None]:
    """Score-only: the answers of ``generations=FILE`` and its stamp, checked against the records;
    ``errors`` gets the rows that cannot be read (nested too deep: scored as counted score_errors)."""
    from ccot.inference.generate import prompt_digests

    gen_path = Path(ec.generations)
    if not gen_path.is_file():
        raise FileNotFoundError(f"generations file {gen_path} not found")
    gfile = read_generations_file(gen_path)
    generations = gfile.texts
    if gfile.interrupted_tail:
        log.warning("%s: the last line was cut mid-write and is ignored", gen_path)
    _unmatched_ids({**generations, **gfile.errors}, records, gen_path)
    wanted = {r["id"] for r in records}
    errors.update({i: e for i, e in gfile.errors.items() if i in wanted})
    if errors:
        print(f"ccot eval: {len(errors)} rows of {gen_path} cannot be read and are scored as score_error rows (first: "
              f"{next(iter(errors.values()))})", file=sys.stderr)
    stamp = read_stamp(gen_path)
    if stamp is not None and stamp.get("variant") not in (None, variant):
        raise ValueError(f"{gen_path} was generated for variant {stamp['variant']!r} (its stamp) but variant="
                         f"{variant} was asked; pass variant={stamp['variant']}")
    if stamp is not None and stamp.get("prompt_sha"):
        family = (stamp.get("settings") or {}).get("family") or dict(ec.family)
        stale = changed_prompts(stamp, prompt_digests(records, variant, family), generations)
        if stale:
            raise ConfigError(f"{gen_path}: {len(stale)} answers were generated for other prompts than the records' "
                              f"(the dataset was rebuilt since? first: {', '.join(stale[:10])}); scoring them "
                              "against the new records would be wrong. Regenerate: ccot eval with the model and "
                              f"out_dir={gen_path.parent} (it regenerates exactly those)")
    _missing_check(ec, records, generations, gen_path, errors)
    return generations, stamp


def _generate(ec: EvalConfig, records: list[dict[str, Any]], settings: GenerationSettings, model: SharedModel,
              gen_path: Path, errors: dict[str, str], ranks: EvalRanks) -> tuple[dict[str, str], dict]:
    """Generate every answer not yet in ``gen_path`` (resumed under the same stamp); returns all answers and the stamp.
    Under several processes each rank generates its share and rank 0 merges them (:mod:`ccot.eval.ranks`)."""
    from ccot.inference.generate import prompt_digests

    stamp = generation_stamp(model=settings.model_path, adapter=settings.adapter, variant=settings.variant,
                             settings=settings.stamp_settings(), dataset=ec.dataset,
                             prompts=prompt_digests(records, settings.variant, dict(settings.family)))
    if settings.adapter:  # pickled, missing or unreadable weights are refused before anything is written
        from ccot.model.loading import check_adapter

        check_adapter(settings.adapter)
    old_stamp = read_stamp(gen_path) if ranks.is_main else None
    if ranks.size > 1:
        generations, changed = generate_across_ranks(ranks, records, gen_path, stamp, settings.batch_size,
                                                     lambda todo, path: _generate_into(todo, path, settings, model, errors),
                                                     errors)
    else:
        # with the shards of an interrupted run across processes, if any
        changed, generations = claim_with_shards(gen_path, stamp, [str(r["id"]) for r in records]), None
    if not ranks.is_main:
        return generations, stamp
    if changed:
        print(f"ccot eval: {len(changed)} answers in {gen_path} were generated for another prompt (the dataset was "
              f"rebuilt: first {', '.join(changed[:5])}); regenerating them")
    elif old_stamp is not None and old_stamp.get("dataset_manifest_sha") not in (None, stamp.get("dataset_manifest_sha")):
        print(f"ccot eval: the dataset's manifest changed since {gen_path} was started; every stamped prompt is "
              "unchanged, so the answers are kept")
    if generations is None:
        generations = _generate_into(records, gen_path, settings, model, errors)
    _missing_check(ec, records, generations, gen_path)
    return generations, stamp


def _generate_into(records: Sequence[dict[str, Any]], path: Path, settings: GenerationSettings, model: SharedModel,
                   errors: dict[str, str]) -> dict[str, str]:
    """The backend's generation of every record not yet in ``path``; all answers in ``path``."""
    s = settings
    common = dict(model=s.model_path, adapter=s.adapter, variant=s.variant, family=dict(s.family),
                  max_new_tokens=s.max_new_tokens, min_pixels=s.min_pixels, max_pixels=s.max_pixels,
                  structured=s.structured, dtype=s.dtype, errors=errors)
    if s.backend == "hf":
        from ccot.inference.generate import generate_hf

        return generate_hf(records, path, batch_size=s.batch_size, device=s.device, loaded=model.get, **common)
    from ccot.inference.generate import generate_vllm

    v = s.vllm
    return generate_vllm(records, path, batch_size=v.batch_size, max_model_len=v.max_model_len,
                         gpu_memory_utilization=v.gpu_memory_utilization,
                         tensor_parallel_size=v.tensor_parallel_size, **common)


def _evaluate(cfg: DictConfig, ec: EvalConfig, variant_info: dict[str, Any], ranks: EvalRanks) -> int:
    from ccot.experiment import check_dataset
    from ccot.scoring.protocol import labeller_agents
    from ccot.versions import check_versions

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    mcfg = resolve_metrics(metrics_cfg_of(ec.metrics, ec.variant, ec.comparison))  # validated once, before any work
    reward = load_reward_weights(ec.reward)  # the eval/reward config, validated before any work too
    score_only = bool(ec.generations)
    if score_only and (ec.teacher_forcing or ec.consistency.intervention):
        probe = "teacher_forcing=true" if ec.teacher_forcing else "consistency.intervention=true"
        raise ValueError(f"ccot eval: {probe} needs a model (model_path= / adapter=), not generations=")
    if not score_only and not ec.out_dir:
        raise ValueError("ccot eval: set out_dir=DIR for the generations and scores")
    if not score_only and ec.model_path is None and ec.adapter is None:
        raise ValueError("ccot eval: set model_path=ID_OR_PATH, adapter=DIR, or generations=FILE (scoring only)")
    check_dataset(cfg, ec.dataset)  # experiment=paper: the dataset must carry the comparison's labeller
    records = load_records(ec.dataset, ec.split, ec.limit, data_root=ec.data_root)
    check_versions(records, ec.dataset, ec.strict_versions, "eval")
    agents = labeller_agents(ec.dataset)  # the contact test's agents, for the run and its probes alike
    gc.freeze()  # the records live to the end: keep the cycle collector from rescanning their millions of objects
    generation_errors: dict[str, str] = {}  # id -> why no answer could be generated (an unreadable image)
    settings, model = None, None
    if score_only:
        gen_path = Path(ec.generations)
        out_dir = Path(ec.out_dir) if ec.out_dir else gen_path.parent
        generations, stamp = _read_generations(ec, records, mcfg.variant, generation_errors)
        mode, inference = "score-only", inference_from_stamp(stamp)
    else:
        out_dir = Path(ec.out_dir)
        gen_path = out_dir / "generations.jsonl"
        settings = ranks.place(GenerationSettings.from_config(ec))  # several processes: one GPU each
        model = SharedModel(settings)  # loaded on first use, once, for generation and both probes
        generations, stamp = _generate(ec, records, settings, model, gen_path, generation_errors, ranks)
        if not ranks.is_main:
            return 0  # rank 0 scores the merged answers
        mode, inference = f"generate ({settings.backend})", settings.inference_card()
    run_info = {
        "inference": inference,
        "mode": mode,
        "dataset": str(ec.dataset),
        "split": str(ec.split),
        "generations": str(gen_path),
        "generations_stamp": stamp,
        "model": ec.model_path,
        "adapter": ec.adapter,
        "family": ec.family.get("name"),
        "backend": ec.backend,
        "structured": settings.structured if settings is not None else None,
        "label": ec.label,
        "variant": variant_info,  # which variant was evaluated, and where it came from
        "config_hash": config_hash(cfg),
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    from ccot.scoring.prepare import prepare_records

    prepared = prepare_records(records, mcfg)  # once: the run and its probes score against the same preparation
    scored = [f"generation error: {generation_errors[r['id']]}" if r["id"] in generation_errors else p
              for r, p in zip(records, prepared, strict=True)]  # no answer: a score_error row, left out of every metric
    rows, summary = score_and_write(records, generations, out_dir, mcfg, run_info, dataset=ec.dataset,
                                    split=str(ec.split), seeds=seeds_of(ec.seed, ec.adapter), prepared=scored,
                                    reward=reward, agents=agents)
    if ec.teacher_forcing:
        from ccot.eval.teacher_forcing import run_teacher_forcing

        summary["teacher_forcing"] = run_teacher_forcing(records, out_dir, settings, model, mcfg, summary,
                                                         prepared=prepared, agents=agents, reward=reward)
        write_json(out_dir / "summary.json", summary)
    if ec.consistency.intervention:
        from ccot.eval.intervention import run_intervention

        summary["consistency"]["cot_effect"] = run_intervention(records, out_dir, settings, model, mcfg, rows,
                                                                prepared=prepared, agents=agents, reward=reward)
        write_json(out_dir / "summary.json", summary)
    if ec.print_summary:
        missing = summary.get("n_missing_generations") or 0
        count = f"N={len(records)}, {missing} missing" if missing else f"{len(records)} records"
        print(format_summary(summary, f"ccot eval: {count}, variant {summary['variant']}, {mode} -> {out_dir}"))
        if summary.get("teacher_forcing"):
            from ccot.eval.teacher_forcing import format_teacher_forcing

            print(format_teacher_forcing(summary["teacher_forcing"]))
        print(format_consistency(summary))
    return 0
