"""GRPO post-training of a ``ccot train`` LoRA adapter on the evaluator's per-sample reward.

``ccot grpo dataset=DIR adapter=SFT_RUN out_dir=OUT [grpo=default|tiny]`` continues the SFT adapter
with TRL's ``GRPOTrainer`` on its vision-language path. Read top to bottom, :func:`run`:

1. validates the config (pydantic) and the inputs: the SFT run (``adapter_config.json``, its
   ``config.yaml`` for the variant and the image budget) and the dataset;
2. reads the prompts from ``<dataset>/train.jsonl`` only (:func:`train_prompts` refuses a record whose
   ``split`` is not ``train`` or whose id is also in ``val.jsonl`` / ``test.jsonl``), runs the SFT
   preflight on them (records, images decoded once, token budget), lists their ids in
   ``OUT/prompt_ids.json``;
3. builds the prompts with the project's own message code
   (:func:`ccot.labels.prompt.messages_for_variant`, the messages SFT trains on and ``ccot eval``
   generates from) and their images with :func:`ccot.model.processing.load_images`; TRL renders
   them with the SFT run's processor (its chat template, its image budget);
4. loads the base with the SFT adapter on top, trainable (``PeftModel.from_pretrained(...,
   is_trainable=True)``: the adapter's parameters train, the base stays frozen); with ``beta > 0``
   TRL copies it into a frozen ``ref`` adapter, the KL anchor;
5. scores every completion with ``ccot.scoring.rewarder.RewardScorer.score`` (part B's ``total``;
   the components are logged through TRL's ``log_metric``);
6. writes ``grpo_log.jsonl`` (one row per step), ``rollouts.jsonl`` (every scored completion),
   ``grpo.png`` (reward and loss), the adapter
   (``default`` only, not TRL's ``ref`` copy), the processor, ``config.yaml`` and ``prompt_ids.json``
   into ``OUT`` through :func:`ccot.outputs.stage_output` (lock, write aside, publish at the end).

``OUT`` is an adapter folder like a ``ccot train`` run's: ``ccot eval adapter=OUT`` and
``ccot closed-loop policy=model model.adapter=OUT`` load it (base from ``adapter_config.json``,
processor from the folder).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from pydantic import BaseModel, ConfigDict, Field, StrictBool

from ccot.config import ConfigError, config_hash, validate_config
from ccot.config_models import StrictSection
from ccot.experiment import Comparison, check_labeller
from ccot.scoring.reward import REWARD_KEYS, RewardWeights  # REWARD_KEYS: the reward's components, total last

log = logging.getLogger(__name__)

LOG_FILE = "grpo_log.jsonl"
ROLLOUTS_FILE = "rollouts.jsonl"  # every scored completion of every rank: step, rank, record id, text, reward block
PROMPT_IDS_FILE = "prompt_ids.json"
PLOT_FILE = "grpo.png"
REWARD_NAME = "ccot_reward"  # the reward function's name in TRL's logs (rewards/ccot_reward/mean)
COMPONENT_PREFIX = "ccot_reward/"  # log_metric keys of the reward's components
HELD_OUT_SPLITS = ("val", "test")

__all__ = ["ConfigError", "RewardFunction", "run", "train_prompts", "validate"]


# --------------------------------------------------------------------------- config schema


class GrpoSection(StrictSection):
    max_steps: int = Field(gt=0)
    lr: float = Field(gt=0)
    lr_scheduler: str
    warmup_ratio: float = Field(ge=0, lt=1)
    weight_decay: float = Field(ge=0)
    max_grad_norm: float = Field(ge=0)
    beta: float = Field(ge=0)
    num_generations: int = Field(ge=2)
    per_device_batch_size: int = Field(gt=0)
    grad_accum: int = Field(gt=0)
    max_completion_length: int = Field(gt=0)
    temperature: float = Field(gt=0)
    top_p: float = Field(gt=0, le=1)
    top_k: int = Field(ge=0)
    num_iterations: int = Field(gt=0)
    epsilon: float = Field(gt=0)
    loss_type: str
    scale_rewards: Literal["group", "batch", "none"]
    mask_truncated_completions: StrictBool
    bf16: Literal["auto"] | StrictBool
    attn_implementation: str | None
    gradient_checkpointing: StrictBool
    disable_dropout: StrictBool  # TRL's: dropout off in the policy and its reference (lora/default has 0.05)
    ds3_gather_for_generation: StrictBool
    save_steps: int | None = Field(gt=0)
    use_vllm: StrictBool
    vllm_mode: Literal["colocate", "server"]
    vllm_gpu_memory_utilization: float = Field(gt=0, le=1)
    vllm_server_base_url: str | None


class GrpoRunConfig(BaseModel):
    """The composed ``configs/grpo.yaml``: wrong types and ranges are refused naming the key."""

    model_config = ConfigDict(extra="allow")  # the reward weights' group is validated by ccot.scoring.reward
    dataset: str
    adapter: str
    out_dir: str
    overwrite: StrictBool
    seed: int
    limit: int | None = Field(gt=0)
    progress: StrictBool
    comparison: Comparison | None = None  # comparison=paper: the dataset must carry its labeller
    grpo: GrpoSection


class _SftData(BaseModel):
    model_config = ConfigDict(extra="allow")
    dataset: str | None = None
    variant: str
    min_pixels: int = Field(gt=0)
    max_pixels: int = Field(gt=0)
    max_length: int = Field(gt=0)


class _SftModel(BaseModel):
    model_config = ConfigDict(extra="allow")
    attn_implementation: str | None = None


class SftRun(BaseModel):
    """What GRPO reads of the SFT run's ``config.yaml`` (a ``ccot train`` run's, or an earlier ``ccot grpo``'s):
    the variant and the image and token budget its adapter was trained with."""

    model_config = ConfigDict(extra="allow")
    data: _SftData
    model: _SftModel = Field(default_factory=_SftModel)


class GrpoInputs(NamedTuple):
    """:func:`validate`'s checked inputs: what every step of the run reads."""

    config: GrpoRunConfig
    dataset: Path
    adapter: Path
    sft: SftRun
    sft_config: DictConfig  # the SFT run's config.yaml as written (its data and model nodes are saved with the run)
    reward: RewardWeights


# --------------------------------------------------------------------------- validation and prompts


def validate(cfg: DictConfig) -> GrpoInputs:
    """Fail fast, before any model work: types and ranges, the reward weights, the dataset (and under
    ``comparison=paper`` its labeller), the SFT run; each is validated once, here.

    Raises:
        ConfigError: a missing or mistyped key, no ``train.jsonl``, a dataset of another labeller than the
            comparison's, an adapter folder that is not a ``ccot train`` run, a batch that holds no whole group.
    """
    for key, what in (("dataset", "the `ccot build` folder with train.jsonl (dataset=DIR)"),
                      ("adapter", "the `ccot train` output folder to continue (adapter=DIR)"),
                      ("out_dir", "the folder for the GRPO adapter and logs (out_dir=DIR)")):
        if OmegaConf.is_missing(cfg, key) or cfg.get(key) is None:
            raise ConfigError(f"ccot grpo: {key} is required: {what}")
    checked = validate_config(cfg, GrpoRunConfig)
    from ccot.scoring.reward import load_reward_weights
    from ccot.train.arguments import require_launch_extras

    require_launch_extras("ccot grpo")  # a DeepSpeed launch without deepspeed: exit 2 before any output

    weights = load_reward_weights(cfg)  # the reward node, checked by the evaluator's own schema
    g = checked.grpo
    if (g.per_device_batch_size * g.grad_accum) % g.num_generations:
        raise ConfigError(f"grpo.per_device_batch_size x grpo.grad_accum = {g.per_device_batch_size * g.grad_accum} "
                          f"completions per step must be a multiple of grpo.num_generations={g.num_generations} "
                          "(each prompt's group of completions is scored together)")
    dataset = Path(checked.dataset).expanduser()
    if not (dataset / "train.jsonl").is_file():
        raise ConfigError(f"dataset={dataset} has no train.jsonl (build one with `ccot build ... dataset={dataset}`)")
    check_labeller(checked.comparison, dataset, "comparison")  # before any model: a wrong build is refused here
    adapter = Path(checked.adapter).expanduser()
    if not (adapter / "adapter_config.json").is_file():
        raise ConfigError(f"adapter={adapter} has no adapter_config.json: give the output folder of a finished "
                          "`ccot train` run (or of a previous `ccot grpo`)")
    if not (adapter / "config.yaml").is_file():
        raise ConfigError(f"adapter={adapter} has no config.yaml: the SFT run's config (variant, image budget) "
                          "is read from it; give a `ccot train` output folder")
    sft = OmegaConf.load(adapter / "config.yaml")
    for key in ("data.variant", "data.min_pixels", "data.max_pixels", "data.max_length"):
        if OmegaConf.select(sft, key, default=None) is None:
            raise ConfigError(f"{adapter / 'config.yaml'} has no {key}: not a `ccot train` run's config")
    sft_run = validate_config(sft, SftRun, f"{adapter / 'config.yaml'}: ")
    from ccot.labels.schema import VARIANTS

    if sft_run.data.variant not in VARIANTS:
        raise ConfigError(f"{adapter / 'config.yaml'}: data.variant={sft_run.data.variant!r}, expected one of "
                          f"{list(VARIANTS)}")
    return GrpoInputs(checked, dataset, adapter, sft_run, sft, weights)


def _ids_of(path: Path) -> set[str]:
    from ccot.jsonl import read_records

    return {str(r["id"]) for r in read_records(path, required_keys=("id",))} if path.is_file() else set()


def train_prompts(dataset: str | Path, limit: int | None = None) -> list:
    """The records of ``<dataset>/train.jsonl`` (each with its ``file:line``): the only prompts GRPO sees.

    Raises:
        ConfigError: a record says it belongs to another split, or its id is also in ``val.jsonl`` /
            ``test.jsonl`` (a held-out scene must never be trained on); the file and line are named.
    """
    from ccot.train.data import read_split

    dataset = Path(dataset)
    records = read_split(dataset / "train.jsonl")
    if limit is not None:
        records = records[:limit]
    held_out = {split: _ids_of(dataset / f"{split}.jsonl") for split in HELD_OUT_SPLITS}
    for item in records:
        rec = item.record
        if rec.get("split", "train") != "train":
            raise ConfigError(f"{item.where}: record {rec['id']} has split={rec.get('split')!r}; "
                              "GRPO prompts must come from the train split only")
        for split, ids in held_out.items():
            if str(rec["id"]) in ids:
                raise ConfigError(f"{item.where}: record {rec['id']} is also in {dataset / (split + '.jsonl')}; "
                                  "GRPO prompts must come from the train split only")
    if not records:
        raise ConfigError(f"{dataset / 'train.jsonl'} holds no record")
    return records


def assert_train_only(prompt_ids: Sequence[str], train_ids: set[str], held_out: set[str]) -> None:
    """Refuse any scored prompt that is not a train record (the check the run makes on its own rollouts)."""
    bad = [i for i in prompt_ids if i not in train_ids or i in held_out]
    if bad:
        raise RuntimeError(f"GRPO scored prompts outside the train split: {sorted(set(bad))[:5]}")


def placeholder_prompt(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The messages with each image item turned into TRL's placeholder ``{"type": "image"}``.

    TRL fills the placeholders, in order, from the row's ``images`` column (the PIL images
    :func:`ccot.model.processing.load_images` loads from the same items), so the rendered prompt
    is the one ``ccot eval`` generates from.
    """
    out = []
    for m in messages:
        content = [{"type": "image"} if part.get("type") == "image" else dict(part) for part in m["content"]]
        out.append({"role": m["role"], "content": content})
    return out


def prompt_dataset(examples: Sequence[Any]):
    """A ``datasets.Dataset`` of ``record_id`` rows whose ``prompt`` and ``images`` are built on access.

    The Arrow table holds only the ids; a transform returns each row's conversational ``prompt``
    (:func:`placeholder_prompt` of the example's messages) and ``images`` (its 12 camera images,
    loaded when TRL draws the row), so no image is held in memory between steps.
    """
    from datasets import Dataset

    from ccot.model.processing import load_images

    by_id = {e.id: e for e in examples}

    def build(batch: dict[str, list]) -> dict[str, list]:
        prompts = [by_id[i].prompt_messages for i in batch["record_id"]]
        return {"record_id": list(batch["record_id"]),
                "prompt": [placeholder_prompt(p) for p in prompts],
                "images": [load_images(p) for p in prompts]}

    ds = Dataset.from_dict({"record_id": [e.id for e in examples]})
    ds.set_transform(build)
    return ds


# --------------------------------------------------------------------------- the reward


def reward_scorer(records: Sequence[dict[str, Any]], weights: RewardWeights, variant: str, dataset: Path):
    """The evaluator's :class:`ccot.scoring.reward.RewardScorer` over the prompt records.

    ``weights``: the config's validated ``reward`` node (the ``eval/reward`` group, as ``ccot eval`` reads
    it); the answer format of the SFT run's variant, the dataset's IDM / follower settings for the
    contact test: the reward ``per_sample.jsonl`` would hold for the same answer.
    """
    from ccot.scoring.protocol import labeller_agents
    from ccot.scoring.rewarder import RewardScorer

    return RewardScorer(records, weights, cfg={"variant": variant}, agents=labeller_agents(dataset))


def _mean(values: Sequence[float | None]) -> float | None:
    """Mean of the values a term has (None: the variant or the record lacks the term)."""
    have = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return sum(have) / len(have) if have else None


class RewardFunction:
    """TRL reward callable: each completion scored by the evaluator's per-sample reward, ``total`` returned.

    TRL calls it once per rollout batch with the completions and the dataset's columns (here
    ``record_id``); ``scorer.score(ids, texts)`` (:class:`ccot.scoring.reward.RewardScorer`) returns
    each answer's reward block. The components' batch means go to TRL's metrics through
    ``log_metric`` (``ccot_reward/<component>``, averaged per logging step like TRL's own reward
    stats). The ids scored since the last :meth:`drain` are kept for the per-step log.
    """

    __name__ = REWARD_NAME

    def __init__(self, scorer: Any):
        self.scorer = scorer
        self.scored_ids: list[str] = []
        self.components: dict[str, list[float | None]] = defaultdict(list)
        self.rollouts: list[dict[str, Any]] = []

    @staticmethod
    def completion_text(completion: Any) -> str:
        """A conversational completion ``[{"role": "assistant", "content": text}]`` (or plain text) -> text."""
        if isinstance(completion, str):
            return completion
        content = completion[-1]["content"]
        if isinstance(content, list):  # structured content blocks
            return "".join(part.get("text", "") for part in content if part.get("type") == "text")
        return str(content)

    def __call__(self, prompts: list, completions: list, record_id: list[str], log_metric=None, **_: Any) -> list[float]:
        ids = [str(r) for r in record_id]
        texts = [self.completion_text(c) for c in completions]
        rows = self.scorer.score(ids, texts)
        self.rollouts.extend({"record_id": i, "text": t, "reward": r} for i, t, r in zip(ids, texts, rows, strict=True))
        for key in REWARD_KEYS:
            values = [r.get(key) for r in rows]
            self.components[key].extend(values)
            mean = _mean(values)
            if log_metric is not None and mean is not None:
                log_metric(COMPONENT_PREFIX + key, mean)
        self.scored_ids.extend(ids)
        return [float(r["total"]) for r in rows]

    def drain(self) -> tuple[list[str], dict[str, list[float | None]], list[dict[str, Any]]]:
        """The ids scored, each component's values and the scored completions since the last call (then forgotten)."""
        drained = (self.scored_ids, dict(self.components), self.rollouts)
        self.scored_ids, self.components, self.rollouts = [], defaultdict(list), []
        return drained


def merge_drained(parts: Sequence[tuple[int, list[str], dict[str, list[float | None]], list[dict[str, Any]]]]
                  ) -> tuple[list[str], dict[str, float | None], list[dict[str, Any]]]:
    """Every rank's :meth:`RewardFunction.drain` of a step, ``(rank, ids, component values, rollouts)`` in rank
    order -> the distinct ids, each component's mean over all completions, and the rollouts tagged with their rank."""
    ids: list[str] = []
    values: dict[str, list[float | None]] = defaultdict(list)
    rollouts: list[dict[str, Any]] = []
    for rank, rank_ids, components, rank_rollouts in parts:
        ids.extend(rank_ids)
        for key, vals in components.items():
            values[key].extend(vals)
        rollouts.extend({"rank": rank, **r} for r in rank_rollouts)
    return list(dict.fromkeys(ids)), {k: _mean(v) for k, v in values.items()}, rollouts


# --------------------------------------------------------------------------- zero-std groups: why, and what helps

# The causes of a group whose completions all got the same reward (no advantage, no gradient), and the remedy that
# fits each (docs/training.md, "Zero-std groups").
ZERO_STD_CAUSES = {
    "unparsed": "nothing parsed (every completion failed the format gate, so each totals the floor): lower "
                "grpo.temperature (e.g. 0.7), format first (a better SFT adapter, or a higher reward.format weight), "
                "a longer grpo.max_completion_length if completions are cut (clipped_ratio); structured decoding of "
                "the rollouts is not wired into ccot grpo",
    "identical": "every completion the same text (a confident policy): raise grpo.temperature or "
                 "grpo.num_generations",
    "same_reward": "different completions, the same reward (the reward cannot tell them apart): raise "
                   "grpo.num_generations or grpo.temperature",
}


def zero_std_groups(rollouts: Sequence[dict[str, Any]], num_generations: int) -> dict[str, int]:
    """How many of a step's groups had zero reward std, by cause (:data:`ZERO_STD_CAUSES`), and how many groups.

    A group is a prompt's ``num_generations`` completions of the step (``rollouts`` in the gathered order, as
    TRL groups them); its std is zero as TRL's ``frac_reward_zero_std`` counts it (within 1e-8). Cause:
    ``unparsed`` when every completion has ``format`` 0, else ``identical`` when every text is the same, else
    ``same_reward``.
    """
    by_prompt: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rollouts:
        by_prompt[str(r["record_id"])].append(r)
    counts = {"groups": 0, **{cause: 0 for cause in ZERO_STD_CAUSES}}
    for members in by_prompt.values():
        for start in range(0, len(members), num_generations):  # a prompt drawn twice in one step: two groups
            group = members[start:start + num_generations]
            counts["groups"] += 1
            totals = np.array([float(r["reward"]["total"]) for r in group], dtype=np.float64)
            if len(group) < 2 or not np.isclose(np.std(totals), 0.0, rtol=0.0, atol=1e-8):
                continue
            if all(r["reward"].get("format") == 0 for r in group):
                counts["unparsed"] += 1
            elif len({r["text"] for r in group}) == 1:
                counts["identical"] += 1
            else:
                counts["same_reward"] += 1
    return counts


def zero_std_totals(rows: Sequence[dict[str, Any]]) -> dict[str, int]:
    """The log rows' ``zero_std_groups`` summed: ``groups`` and each cause of :data:`ZERO_STD_CAUSES`."""
    return {k: sum((r.get("zero_std_groups") or {}).get(k, 0) for r in rows) for k in ("groups", *ZERO_STD_CAUSES)}


def zero_std_advice(rows: Sequence[dict[str, Any]]) -> str | None:
    """The end-of-run warning: the share of zero-std groups over the run's log rows and, for each cause that
    occurred, its share and remedy; None when half the groups or fewer had zero std."""
    totals = zero_std_totals(rows)
    groups = totals["groups"]
    causes = {c: totals[c] for c in ZERO_STD_CAUSES}
    zero = sum(causes.values())
    if not groups or zero / groups <= 0.5:
        return None
    lines = [f"warning: {zero} of {groups} groups ({100 * zero / groups:.0f} %) had every completion scored the "
             "same (zero advantage, no gradient; grpo_log.jsonl's zero_std_groups has them per step):"]
    lines += [f"  {n} ({100 * n / groups:.0f} %) {ZERO_STD_CAUSES[c]}" for c, n in causes.items() if n]
    return "\n".join(lines)


# --------------------------------------------------------------------------- log, plot, callbacks


def log_row(step: int, logs: dict[str, Any], components: dict[str, float], prompt_ids: list[str],
            zero_std: dict[str, int] | None = None) -> dict[str, Any]:
    """One ``grpo_log.jsonl`` row from TRL's logs of a step, the reward's component means and the step's
    zero-std groups by cause (:func:`zero_std_groups`)."""
    def num(key: str) -> float | None:
        v = logs.get(key)
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)

    rewards = {k: (num(COMPONENT_PREFIX + k) if COMPONENT_PREFIX + k in logs else components.get(k))
               for k in REWARD_KEYS}
    return {"step": int(step), "reward_mean": num("reward"), "reward_std": num("reward_std"),
            "frac_reward_zero_std": num("frac_reward_zero_std"), "kl": num("kl"), "loss": num("loss"),
            "rewards": rewards, "lr": num("learning_rate"), "grad_norm": num("grad_norm"),
            "completion_mean_length": num("completions/mean_length"),
            "clipped_ratio": num("completions/clipped_ratio"), "entropy": num("entropy"),
            "zero_std_groups": zero_std, "prompt_ids": prompt_ids}


def read_log(out_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of ``grpo_log.jsonl``."""
    path = Path(out_dir) / LOG_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def plot_rewards(rows: list[dict[str, Any]], path: Path, title: str = "") -> Path | None:
    """``grpo.png``: mean total reward (band: the std over completions) with its components, and loss / KL."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r for r in rows if "step" in r and r.get("reward_mean") is not None]
    if not steps:
        return None
    x = [r["step"] for r in steps]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), dpi=110, sharex=True)
    mean = [r["reward_mean"] for r in steps]
    std = [r["reward_std"] or 0.0 for r in steps]
    top.plot(x, mean, "o-", lw=1.8, ms=3, color="black", label="total (mean over completions)")
    top.fill_between(x, [m - s for m, s in zip(mean, std, strict=True)], [m + s for m, s in zip(mean, std, strict=True)],
                     color="black", alpha=0.12)
    for k in REWARD_KEYS[:-1]:
        vals = [r["rewards"].get(k) for r in steps]
        if any(v is not None for v in vals):
            top.plot(x, vals, ".-", lw=1.0, ms=3, alpha=0.8, label=k)
    top.set_ylabel("reward")
    top.grid(alpha=0.3)
    top.legend(fontsize=7, ncol=2)
    loss = [(r["step"], r["loss"]) for r in steps if r.get("loss") is not None]
    if loss:
        bottom.plot(*zip(*loss, strict=True), ".-", lw=1.2, label="GRPO loss")
    kl = [(r["step"], r["kl"]) for r in steps if r.get("kl") is not None]
    if kl:
        bottom.plot(*zip(*kl, strict=True), ".-", lw=1.2, label="KL to the SFT adapter")
    zero = [(r["step"], r["frac_reward_zero_std"]) for r in steps if r.get("frac_reward_zero_std") is not None]
    if zero:
        bottom.plot(*zip(*zero, strict=True), ".--", lw=1.0, label="share of zero-std groups")
    bottom.set_xlabel("GRPO step")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=7)
    if title:
        top.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _callbacks(out_dir: Path, reward: RewardFunction, progress: bool, max_steps: int, num_generations: int):
    from tqdm.auto import tqdm
    from transformers import TrainerCallback

    class JsonlLogger(TrainerCallback):
        """One ``grpo_log.jsonl`` row per step (logging_steps=1), from TRL's logs and the reward's components."""

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not logs or "reward" not in logs:  # TRL's logs of a step, the same on every rank
                return
            # every rank drains its reward's buffers each step (TRL calls the reward on every rank with its own
            # completions), so none grows over the run; rank 0 writes them all
            part = (int(args.process_index), *reward.drain())
            if args.world_size > 1:  # every rank logs each step, so every rank joins the gather
                from accelerate.utils import gather_object

                parts = gather_object([part])
            else:
                parts = [part]
            if not state.is_world_process_zero:
                return
            ids, means, rollouts = merge_drained(parts)
            row = log_row(state.global_step, logs, means, ids, zero_std_groups(rollouts, num_generations))
            with open(out_dir / LOG_FILE, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
            with open(out_dir / ROLLOUTS_FILE, "a", encoding="utf-8") as f:
                for r in rollouts:
                    f.write(json.dumps({"step": state.global_step, **r}) + "\n")

    class ProgressBar(TrainerCallback):
        bar = None

        def on_train_begin(self, args, state, control, **kwargs):
            if state.is_world_process_zero:
                self.bar = tqdm(total=max_steps, initial=state.global_step, desc="grpo", dynamic_ncols=True)

        def on_step_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.update(state.global_step - self.bar.n)

        def on_log(self, args, state, control, logs=None, **kwargs):
            if self.bar is not None and logs and "reward" in logs:
                post = {"reward": f"{logs['reward']:.3f}", "zero_std": f"{logs.get('frac_reward_zero_std', 0):.2f}"}
                if logs.get("kl") is not None:
                    post["kl"] = f"{logs['kl']:.4f}"
                self.bar.set_postfix(post)

        def on_train_end(self, args, state, control, **kwargs):
            if self.bar is not None:
                self.bar.close()

    cbs = [JsonlLogger()]
    if progress:
        cbs.append(ProgressBar())
    return cbs


# --------------------------------------------------------------------------- trainer pieces


def grpo_arguments(g: GrpoSection, out_dir: Path, seed: int, bf16: bool):
    """TRL's ``GRPOConfig`` of a ccot ``grpo`` section (one logging row per step, no hub, no tqdm of its own)."""
    from trl import GRPOConfig

    from ccot.train.arguments import checkpointing_args

    vllm = {}
    if g.use_vllm:
        vllm = {"use_vllm": True, "vllm_mode": g.vllm_mode, "vllm_gpu_memory_utilization": g.vllm_gpu_memory_utilization}
        if g.vllm_server_base_url:
            vllm["vllm_server_base_url"] = g.vllm_server_base_url
    return GRPOConfig(
        output_dir=str(out_dir),
        max_steps=int(g.max_steps),
        learning_rate=float(g.lr),
        lr_scheduler_type=g.lr_scheduler,
        warmup_steps=float(g.warmup_ratio),  # a float in [0, 1) is a ratio of the total steps
        weight_decay=float(g.weight_decay),
        max_grad_norm=float(g.max_grad_norm),
        beta=float(g.beta),
        num_generations=int(g.num_generations),
        per_device_train_batch_size=int(g.per_device_batch_size),
        gradient_accumulation_steps=int(g.grad_accum),
        max_completion_length=int(g.max_completion_length),
        temperature=float(g.temperature),
        top_p=float(g.top_p),
        top_k=int(g.top_k),
        num_iterations=int(g.num_iterations),
        epsilon=float(g.epsilon),
        loss_type=g.loss_type,
        scale_rewards=g.scale_rewards,
        mask_truncated_completions=bool(g.mask_truncated_completions),
        bf16=bf16,
        use_cpu=not torch.cuda.is_available(),
        **checkpointing_args(bool(g.gradient_checkpointing)),
        disable_dropout=bool(g.disable_dropout),  # the policy's and the reference's log-probs without dropout noise
        ds3_gather_for_generation=bool(g.ds3_gather_for_generation),  # ZeRO-3 only (docs/training.md)
        logging_steps=1,  # grpo_log.jsonl has one row per step
        save_strategy="steps" if g.save_steps else "no",
        save_steps=int(g.save_steps) if g.save_steps else 500,
        seed=int(seed),
        data_seed=int(seed),
        report_to="none",
        disable_tqdm=True,  # our own bar shows the reward
        remove_unused_columns=False,  # record_id reaches the reward function
        dataloader_num_workers=0,
        log_completions=False,
        **vllm,
    )


def load_policy(adapter: Path, dtype: torch.dtype, attn_implementation: str | None):
    """The base model with the SFT adapter on top, its parameters trainable (``is_trainable=True``), base frozen."""
    from peft import PeftModel

    from ccot.model.loading import base_model_of_adapter, load_model

    base = base_model_of_adapter(adapter)
    model = load_model(base, dtype=dtype, attn_implementation=attn_implementation)
    model = PeftModel.from_pretrained(model, str(adapter), is_trainable=True)
    return model, base


def _train(checked: GrpoRunConfig, adapter: Path, tmp: Path, bf16: bool, attn: str | None, train_ds, reward,
           processor):
    """Load the policy, build TRL's trainer, train; ``(trainer, train result, base model path, tokenizer padding side)``."""
    from transformers import PrinterCallback
    from trl import GRPOTrainer

    g = checked.grpo
    args = grpo_arguments(g, tmp, int(checked.seed), bf16)
    model, base = load_policy(adapter, torch.bfloat16 if bf16 else torch.float32, attn)
    if args.process_index == 0:
        trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        total = sum(p.numel() for p in model.parameters())
        print(f"GRPO policy: {trainable} / {total} parameters trainable (the SFT adapter's), base {base}")
    tokenizer = processor.tokenizer
    padding_side = tokenizer.padding_side
    tokenizer.padding_side = "left"  # TRL pads prompts on the left; restored before the processor is saved
    trainer = GRPOTrainer(model=model, reward_funcs=[reward], args=args, train_dataset=train_ds,
                          processing_class=processor,
                          callbacks=_callbacks(tmp, reward, checked.progress and args.process_index == 0, g.max_steps,
                                               g.num_generations))
    trainer.remove_callback(PrinterCallback)
    result = trainer.train()
    return trainer, result, base, padding_side


# --------------------------------------------------------------------------- the run


def run(cfg: DictConfig) -> int:
    """GRPO on the evaluator's reward: ``ccot grpo dataset=DIR adapter=SFT_RUN out_dir=OUT [grpo=default|tiny]``.

    Writes into ``out_dir`` (see the module docstring and docs/training.md, "GRPO"): the adapter
    and processor, ``config.yaml``, ``prompt_ids.json``, ``grpo_log.jsonl``, ``rollouts.jsonl``, ``grpo.png``.
    Under several processes rank 0 alone takes the folder's lock and writes them; every rank's completions
    are gathered into ``rollouts.jsonl`` (with their ``rank``) and the log's ``prompt_ids`` each step.
    """
    from accelerate import PartialState
    from accelerate.utils import broadcast_object_list
    from transformers import set_seed

    from ccot.outputs import stage_output
    from ccot.train.arguments import agree_launcher_precision, resolve_bf16
    from ccot.train.data import preflight

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    checked, dataset, adapter, sft, sft_config, weights = validate(cfg)  # read below, never cfg's raw keys again
    g = checked.grpo
    d = sft.data
    variant, min_pixels, max_pixels, max_length = d.variant, d.min_pixels, d.max_pixels, d.max_length
    sft_dataset = d.dataset
    if sft_dataset is not None and Path(sft_dataset).expanduser().resolve() != dataset.resolve():
        print(f"note: the SFT run trained on {sft_dataset}; GRPO prompts come from {dataset}/train.jsonl")

    # prompts: the train split only, checked record by record, then the SFT preflight (records, images, budget)
    records = train_prompts(dataset, checked.limit)
    held_out = set().union(*(_ids_of(dataset / f"{s}.jsonl") for s in HELD_OUT_SPLITS))
    from ccot.model.loading import load_processor
    from ccot.outputs import is_main_process

    processor = load_processor(str(adapter), min_pixels, max_pixels)
    main_rank = is_main_process()  # every rank checks its prompts; rank 0 reports
    report = preflight(records, processor, variant, min_pixels, max_pixels, max_length=max_length,
                       progress=checked.progress and main_rank)
    if main_rank:
        print(report.summary().replace("preflight:", "preflight (GRPO prompts, train split):", 1))
    by_id = {str(item.record["id"]): item.record for item in records}
    prompt_ids = [e.id for e in report.examples]
    train_ds = prompt_dataset(report.examples)
    reward = RewardFunction(reward_scorer([by_id[i] for i in prompt_ids], weights, variant, dataset))

    bf16 = resolve_bf16(g.bf16)
    precision_note = agree_launcher_precision(bf16, "grpo.bf16")
    attn = g.attn_implementation if g.attn_implementation is not None else sft.model.attn_implementation
    set_seed(checked.seed)
    # Several processes (accelerate launch / torchrun): rank 0 holds the output folder's lock and writes
    # the files; every rank gets its temporary folder as TRL's output_dir.
    state = PartialState()
    if precision_note and state.is_main_process:
        print(precision_note)
    folder = (stage_output(checked.out_dir, overwrite=checked.overwrite, stage="grpo") if state.is_main_process
              else contextlib.nullcontext(None))
    with folder as tmp:
        shared = [str(tmp) if tmp is not None else None]
        broadcast_object_list(shared)
        tmp = Path(shared[0])
        if not state.is_main_process:
            _train(checked, adapter, tmp, bf16, attn, train_ds, reward, processor)
            state.wait_for_everyone()
            return 0
        # the GRPO config, plus the SFT run's data and model nodes (variant, image budget): the folder is
        # read like a `ccot train` run's, and a further `ccot grpo adapter=OUT` continues it
        saved = {**OmegaConf.to_container(cfg, resolve=True),
                 "data": OmegaConf.to_container(sft_config.data, resolve=True),
                 "model": OmegaConf.to_container(sft_config.model, resolve=True), "sft_adapter": str(adapter)}
        OmegaConf.save(OmegaConf.create(saved), tmp / "config.yaml")
        (tmp / PROMPT_IDS_FILE).write_text(json.dumps(
            {"split": "train", "source": str(dataset / "train.jsonl"), "n": len(prompt_ids), "ids": prompt_ids},
            indent=2) + "\n", encoding="utf-8")
        print(f"GRPO: {len(prompt_ids)} train prompts ({variant} variant), {g.max_steps} steps of "
              f"{g.per_device_batch_size * state.num_processes * g.grad_accum // g.num_generations} prompt(s) x "
              f"{g.num_generations} completions, beta={g.beta}, temperature={g.temperature}, "
              f"max_completion_length={g.max_completion_length}")
        trainer, result, base, padding_side = _train(checked, adapter, tmp, bf16, attn, train_ds, reward, processor)
        policy = trainer.accelerator.unwrap_model(trainer.model)
        policy.save_pretrained(str(tmp), selected_adapters=["default"])  # not TRL's frozen "ref" copy
        processor.tokenizer.padding_side = padding_side
        processor.save_pretrained(str(tmp))
        rows = read_log(tmp)
        assert_train_only([i for r in rows for i in r["prompt_ids"]], set(prompt_ids), held_out)
        first = next((r for r in rows if r.get("reward_mean") is not None), None)
        last = next((r for r in reversed(rows) if r.get("reward_mean") is not None), None)
        zero = [r["frac_reward_zero_std"] for r in rows if r.get("frac_reward_zero_std") is not None]
        summary = {"final": True, "step": trainer.state.global_step, "train_loss": result.training_loss,
                   "reward_first": first and first["reward_mean"], "reward_last": last and last["reward_mean"],
                   "frac_reward_zero_std_mean": sum(zero) / len(zero) if zero else None,
                   "zero_std_groups": zero_std_totals(rows),
                   "prompts": len(prompt_ids), "variant": variant, "sft_adapter": str(adapter), "model_path": base,
                   "config_hash": config_hash(cfg)}
        with open(tmp / LOG_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(summary) + "\n")
        title = f"GRPO, {variant} variant, {len(prompt_ids)} train prompts, {g.num_generations} completions each"
        plot_rewards(rows, tmp / PLOT_FILE, title)
        state.wait_for_everyone()
    out = Path(checked.out_dir).expanduser()
    advice = zero_std_advice(rows)
    if advice:
        print(advice + " (docs/training.md, \"Zero-std groups\")")
    print(f"GRPO: reward {summary['reward_first']} at the first step -> {summary['reward_last']} at step "
          f"{summary['step']}; adapter, processor, {LOG_FILE}, {PLOT_FILE}, {PROMPT_IDS_FILE} in {out}")
    return 0
