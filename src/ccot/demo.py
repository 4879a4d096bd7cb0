"""``ccot demo``: the whole pipeline on the embedded default, on a fresh machine, no arguments.

simulate a small DeepAccident-format set -> build DeepAccident-CCoT -> train the tiny random
Qwen2.5-VL with LoRA for a few minutes -> evaluate it and every model-free baseline -> write the
paper's tables and a few visualisations -> print where everything is.

The tiny model is random-initialised: its numbers only prove the pipeline runs. The baselines'
numbers are meaningful on the simulated data.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from omegaconf import DictConfig

from ccot.config import compose

DISCLAIMER = (
    "NOTE: the tiny Qwen2.5-VL is random-initialised and trained for minutes on CPU; its numbers only prove\n"
    "the pipeline runs end to end. The baselines' numbers (expert, constant velocity, constant speed, the\n"
    "rule-based C-CoT oracle) are meaningful on the simulated data."
)


def _stage(name: str, config: str, overrides: list[str]) -> None:
    from ccot.cli import SUBCOMMANDS, resolve_target

    target = next(s.target for s in SUBCOMMANDS if s.config == config)
    print(f"\n=== ccot {name} {' '.join(overrides)}", flush=True)
    t0 = time.perf_counter()
    result = resolve_target(target)(compose(config, overrides))
    if isinstance(result, int) and result != 0 and name != "scan":
        raise RuntimeError(f"ccot demo: stage {name} failed with status {result}")
    print(f"=== {name} done in {time.perf_counter() - t0:.1f} s", flush=True)


def run(cfg: DictConfig) -> int:
    """The end-to-end run on the embedded default (simulator + tiny model); see README.

    Writes under out_dir: sim/ (DeepAccident root), dataset/ (records), train/ (adapter),
    eval/ (the tiny model's scores), baselines/, tables/ (Markdown, LaTeX, CSV), viz/.
    """
    out = Path(cfg.out_dir).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        if not cfg.overwrite:
            raise FileExistsError(f"{out} exists and is not empty; pass overwrite=true to replace the demo's outputs")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    print(DISCLAIMER)
    t0 = time.perf_counter()
    d = {k: out / k for k in ("sim", "dataset", "train", "eval", "baselines", "tables", "viz", "viz_baseline")}
    st = cfg.extra
    _stage("simulate", "simulate", [f"out_dir={d['sim']}", f"seed={cfg.seed}", f"num_scenarios={cfg.num_scenarios}",
                                    *st.simulate])
    _stage("build", "build", [f"data_root={d['sim']}", f"out_dir={d['dataset']}", *st.build])
    steps = [f"train.epochs={cfg.train_epochs}"]
    if cfg.train_max_steps is not None:
        steps.append(f"train.max_steps={cfg.train_max_steps}")
    _stage("train", "train", [f"data.dataset={d['dataset']}", f"out_dir={d['train']}", f"seed={cfg.seed}", *st.train,
                              *steps])
    _stage("eval", "eval", [f"dataset={d['dataset']}", f"adapter={d['train']}", f"out_dir={d['eval']}",
                            f"batch_size={cfg.eval_batch_size}", f"max_new_tokens={cfg.max_new_tokens}",
                            "label='tiny random Qwen2.5-VL with LoRA, pipeline check only'", *st.eval])
    _stage("baselines", "baselines", [f"dataset={d['dataset']}", f"out_dir={d['baselines']}", *st.baselines])
    runs = [
        f"{{dir: {d['baselines'] / 'oracle'}, label: 'Rule-based C-CoT oracle (baseline)', tables: [1, 2], variant: full}}",
        f"{{dir: {d['baselines'] / 'expert'}, label: 'Expert (recorded future)', tables: [1]}}",
        f"{{dir: {d['baselines'] / 'ego_mlp'}, label: 'Ego-status MLP (blind)', tables: [1]}}",
        f"{{dir: {d['baselines'] / 'constant_velocity'}, label: 'Constant velocity (blind)', tables: [1]}}",
        f"{{dir: {d['baselines'] / 'constant_acceleration'}, label: 'Constant acceleration (blind)', tables: [1]}}",
        f"{{dir: {d['baselines'] / 'constant_speed'}, label: 'Constant speed along the path', tables: [1]}}",
        f"{{dir: {d['eval']}, label: 'Tiny random Qwen2.5-VL (pipeline check)', tables: [1]}}",
    ]
    _stage("tables", "tables", [f"out_dir={d['tables']}", f"runs=[{', '.join(runs)}]", *st.tables])
    _stage("viz", "viz", [f"dataset={d['dataset']}", f"eval_dir={d['eval']}", f"out_dir={d['viz']}", f"limit={cfg.viz_limit}", *st.viz])
    _stage("viz", "viz", [f"dataset={d['dataset']}", f"eval_dir={d['baselines'] / 'oracle'}",
                          f"out_dir={d['viz_baseline']}", f"limit={cfg.viz_limit}",
                          *st.viz])
    table1 = d["tables"] / "table1.md"
    print(f"\nccot demo finished in {time.perf_counter() - t0:.0f} s. Outputs under {out}:")
    for key, what in [("sim", "simulated DeepAccident root"), ("dataset", "DeepAccident-CCoT records + manifest.json"),
                      ("train", "LoRA adapter, train_log.jsonl"), ("eval", "tiny model: generations, per_sample, summary"),
                      ("baselines", "baselines: generations and scores"), ("tables", "Table 1 / Table 2 (md, tex, csv)"),
                      ("viz", "tiny model visualisations (index.html)"),
                      ("viz_baseline", "oracle visualisations (index.html)")]:
        print(f"  {d[key]}  {what}")
    if table1.is_file():
        print(f"\n{table1.read_text()}")
    print(DISCLAIMER)
    return 0
