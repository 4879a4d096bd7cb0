"""GRPO on the demo-size set (tiny Qwen2.5-VL, CPU): does it raise the evaluator's reward without hurting parsing?

    python scripts/bench_grpo.py                       # 16 scenarios, SFT as the demo, then 30 GRPO steps
    python scripts/bench_grpo.py --steps 60 --seed 1 --num-generations 8 --temperature 1.2
    python scripts/bench_grpo.py --out /tmp/bench_grpo --skip-closed-loop
    python scripts/bench_grpo.py --out /tmp/bench_grpo --report-only   # the report again from OUT's files, no stage run

Simulates the demo's set (``ccot demo``'s defaults: 16 scenarios, ego view), builds it, pre-trains
the tiny base on its train split, fine-tunes the demo's SFT adapter (``train=tiny lora=tiny``,
12 epochs), then runs ``ccot grpo grpo=tiny`` for ``--steps`` steps from that adapter. Reports:

- the GRPO reward curve (mean total reward per step, the share of zero-std groups);
- per-term curves: the mean of every reward term (``ccot.scoring.reward.REWARD_KEYS``) per step, over all the
  step's completions (``grpo_log.jsonl``) and over its parsed ones (``format`` 1, from ``rollouts.jsonl``: an
  unparsed completion takes every term's worst value, so the all-completion means move with the parse rate),
  each as its first- vs last-quarter mean, drawn in ``OUT/grpo_terms.png`` (one line per term);
- the zero-std groups by cause (``grpo_log.jsonl``'s ``zero_std_groups``: unparsed, identical, same_reward);
- ``ccot eval`` (greedy decoding, unconstrained) before and after GRPO, on the train prompts GRPO
  saw and on the val split: parse rate (answers valid under the variant's schema), the mean reward
  block of ``summary.json`` (every term; the parsed plans outside the kinematic envelope and the bounds they
  break), risk and meta-action accuracy, L2;
- ``ccot closed-loop policy=model`` before and after on the val scenarios: collision rate, NeuroNCAP
  score, progress.

Not part of the test suite; every stage is the real CLI stage. Prints one JSON summary at the end
(also written to OUT/bench_grpo.json).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
for _var in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE"):
    os.environ.setdefault(_var, "1")

from ccot.cli import main as ccot  # noqa: E402
from ccot.jsonl import read_records  # noqa: E402
from ccot.scoring.reward import REWARD_KEYS  # noqa: E402


def stage(*args: str) -> float:
    t0 = time.perf_counter()
    print(f"\n=== ccot {' '.join(args)}", flush=True)
    status = ccot(list(args))
    if status not in (0, None):
        raise SystemExit(f"stage {args[0]} failed with status {status}")
    return time.perf_counter() - t0


def eval_numbers(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    sub = s["subsets"]["mixed"]
    block = ((s.get("reward") or {}).get("subsets") or {}).get("mixed") or {}

    def mean_of(key):
        v = block.get(key)
        return None if v is None else round(float(v), 4)

    return {"n": sub.get("n"), "parse_rate": None if sub.get("schema_invalid_rate") is None
            else round(1 - float(sub["schema_invalid_rate"]), 4),
            "reward_total": mean_of("total"), "reward_terms": {k: mean_of(k) for k in REWARD_KEYS[:-1]},
            "n_infeasible": (s.get("reward") or {}).get("n_infeasible"),
            "envelope_broken": (s.get("reward") or {}).get("envelope_broken"),
            "risk_acc": sub.get("risk_acc"), "meta_action_acc": sub.get("meta_action_acc"),
            "l2_avg@3s": sub.get("l2_avg@3s")}


def mean_or_none(values) -> float | None:
    """The mean of the values that are not None, to 4 places; None where there are none."""
    vals = [v for v in values if v is not None]
    return round(statistics.mean(vals), 4) if vals else None


def quarter_means(values: list[float | None]) -> list[float | None]:
    """[mean of the first quarter of the steps, mean of the last quarter], the steps without a value left out."""
    k = max(1, len(values) // 4)
    return [mean_or_none(values[:k]), mean_or_none(values[-k:])]


def parsed_term_curves(rollouts: Path, steps: list[int]) -> dict[str, list[float | None]]:
    """Per term, its mean per step over the step's parsed completions (``format`` 1); None where none parsed."""
    by_step: dict[int, list[dict]] = {s: [] for s in steps}
    for r in read_records(rollouts):
        if r["reward"].get("format") == 1 and r["step"] in by_step:
            by_step[r["step"]].append(r["reward"])
    return {k: [mean_or_none(b.get(k) for b in by_step[s]) for s in steps] for k in REWARD_KEYS}


def plot_terms(steps: list[int], all_curves: dict, parsed_curves: dict, zero: dict[str, list[int]], path: Path) -> None:
    """``grpo_terms.png``: one line per reward term per step, over all completions and over the parsed ones; the
    total; the zero-std groups by cause."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), dpi=100, sharex=True)
    cmap = plt.get_cmap("tab20")
    for ax, curves, title in ((axes[0, 0], all_curves, "every completion (grpo_log.jsonl)"),
                              (axes[0, 1], parsed_curves, "parsed completions only (format 1)")):
        for i, k in enumerate(REWARD_KEYS[:-1]):
            pts = [(s, v) for s, v in zip(steps, curves[k], strict=True) if v is not None]
            if pts:
                flat = len({v for _, v in pts}) == 1  # overdrawn by the other flat lines at its value: say so
                ax.plot(*zip(*pts, strict=True), ".-", lw=1.0, ms=3, color=cmap(i),
                        label=f"{k} ({pts[0][1]:g} at every step)" if flat else k)
        ax.set_title(f"mean of each reward term per step: {title}", fontsize=9)
        ax.set_ylim(-1.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2, loc="lower right")
    for curves, style, label in ((all_curves, "o-", "every completion"), (parsed_curves, "s--", "parsed only")):
        pts = [(s, v) for s, v in zip(steps, curves["total"], strict=True) if v is not None]
        if pts:
            axes[1, 0].plot(*zip(*pts, strict=True), style, lw=1.2, ms=3, label=label)
    axes[1, 0].set_title("mean total per step (scale [-2, 10])", fontsize=9)
    axes[1, 0].grid(alpha=0.3)
    axes[1, 0].legend(fontsize=7)
    bottom = [0] * len(steps)
    for cause in ("unparsed", "identical", "same_reward"):
        axes[1, 1].bar(steps, zero[cause], bottom=bottom, label=cause)
        bottom = [b + c for b, c in zip(bottom, zero[cause], strict=True)]
    axes[1, 1].plot(steps, zero["groups"], "k_", ms=10, label="groups of the step")
    axes[1, 1].set_ylim(0, max(zero["groups"] or [1]) + 0.5)
    axes[1, 1].set_title("zero-std groups per step, by cause", fontsize=9)
    axes[1, 1].legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("GRPO step")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def closed_loop_numbers(out: Path) -> dict:
    g = json.loads((out / "summary.json").read_text())["groups"]["all"]
    return {k: g.get(k) for k in ("n", "collision_rate", "at_fault_collision_rate", "ncap_score", "progress", "replans",
                                  "unparseable_rate")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="outputs/bench_grpo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-scenarios", type=int, default=16)
    p.add_argument("--sft-epochs", type=float, default=12)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--num-generations", type=int, default=4)
    p.add_argument("--prompts-per-step", type=int, default=2)
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--lr", type=float, default=None, help="grpo.lr (default: grpo/tiny.yaml's)")
    p.add_argument("--max-new-tokens", type=int, default=400)
    p.add_argument("--skip-closed-loop", action="store_true")
    p.add_argument("--reuse", action="store_true", help="keep sim/, dataset/ and sft/ of a previous run in --out")
    p.add_argument("--report-only", action="store_true",
                   help="run no stage: the report again from the files of a finished run in --out")
    a = p.parse_args(argv)
    out = Path(a.out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    d = {k: out / k for k in ("sim", "dataset", "sft", "grpo")}
    times: dict[str, float] = {}

    previous = out / "bench_grpo.json"
    if a.report_only:
        if not (d["grpo"] / "grpo_log.jsonl").is_file():
            raise SystemExit(f"--report-only: {d['grpo'] / 'grpo_log.jsonl'} is missing: no finished run in {out}")
        old = json.loads(previous.read_text()) if previous.is_file() else {}
        times = old.get("times_s", {})
        a = argparse.Namespace(**{**vars(a), **old.get("settings", {}), "out": a.out, "report_only": True})
    else:
        if not (a.reuse and (d["sft"] / "adapter_config.json").is_file()):
            times["simulate"] = stage("simulate", f"out_dir={d['sim']}", f"seed={a.seed}", f"num_scenarios={a.num_scenarios}",
                                      "progress=false", "agents=[ego_vehicle]", "overwrite=true")
            times["build"] = stage("build", f"data_root={d['sim']}", f"dataset={d['dataset']}", "progress=false",
                                   "overwrite=true")
            times["sft"] = stage("train", f"dataset={d['dataset']}", f"out_dir={d['sft']}", f"seed={a.seed}", "train=tiny",
                                 "lora=tiny", f"train.epochs={a.sft_epochs}", "train.eval_every_steps=null", "overwrite=true")
        grpo = ["grpo", "grpo=tiny", f"dataset={d['dataset']}", f"adapter={d['sft']}", f"out_dir={d['grpo']}",
                f"seed={a.seed}", "overwrite=true", f"grpo.max_steps={a.steps}", f"grpo.num_generations={a.num_generations}",
                f"grpo.per_device_batch_size={a.num_generations * a.prompts_per_step}", f"grpo.temperature={a.temperature}"]
        if a.lr is not None:
            grpo.append(f"grpo.lr={a.lr}")
        times["grpo"] = stage(*grpo)

    n_train = sum(1 for line in (d["dataset"] / "train.jsonl").open() if line.strip())
    results: dict[str, dict] = {}
    for name, adapter in (("before", d["sft"]), ("after", d["grpo"])):
        for split in ("train", "val"):
            dest = out / f"eval_{name}_{split}"
            if not a.report_only:
                times[f"eval_{name}_{split}"] = stage(
                    "eval", f"dataset={d['dataset']}", f"split={split}", f"adapter={adapter}", f"out_dir={dest}",
                    f"max_new_tokens={a.max_new_tokens}", "batch_size=8", "print_summary=false",
                    *([f"limit={min(n_train, 24)}"] if split == "train" else []))
            results[f"eval_{split}_{name}"] = eval_numbers(dest)
        dest = out / f"closed_loop_{name}"
        if not a.skip_closed_loop and not a.report_only:
            times[f"closed_loop_{name}"] = stage(
                "closed-loop", f"data_root={d['sim']}", "policy=model", f"model.adapter={adapter}", f"out_dir={dest}",
                "scenarios.split=val", "animation.enabled=false", f"model.max_new_tokens={a.max_new_tokens}",
                "model.min_pixels=3136", "model.max_pixels=6272", "progress=false", "overwrite=true")
        if (dest / "summary.json").is_file() and not a.skip_closed_loop:
            results[f"closed_loop_{name}"] = closed_loop_numbers(dest)

    from ccot.train.grpo import read_log

    rows = [r for r in read_log(d["grpo"]) if not r.get("final")]
    steps = [r["step"] for r in rows]
    curve = [[r["step"], round(r["reward_mean"], 4)] for r in rows]
    all_curves = {k: [r["rewards"].get(k) for r in rows] for k in REWARD_KEYS}
    parsed_curves = parsed_term_curves(d["grpo"] / "rollouts.jsonl", steps)
    causes = ("groups", "unparsed", "identical", "same_reward")
    zero = {c: [(r.get("zero_std_groups") or {}).get(c, 0) for r in rows] for c in causes}
    zero_total = {c: sum(v) for c, v in zero.items()}
    plot_terms(steps, all_curves, parsed_curves, zero, out / "grpo_terms.png")
    summary = {
        "settings": vars(a),
        "reward_curve": curve,
        "reward_first_last_quarter": quarter_means([v for _, v in curve]),
        "terms_first_last_quarter": {k: quarter_means(v) for k, v in all_curves.items()},
        "terms_parsed_first_last_quarter": {k: quarter_means(v) for k, v in parsed_curves.items()},
        "zero_std_groups": {**zero_total, "share": round(sum(zero_total[c] for c in causes[1:])
                                                         / max(1, zero_total["groups"]), 4)},
        "frac_reward_zero_std_mean": round(statistics.mean(r["frac_reward_zero_std"] for r in rows), 4),
        "kl_last": rows[-1]["kl"],
        **results,
        "times_s": {key: round(v, 1) for key, v in times.items()},
    }
    (out / "bench_grpo.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("\n" + json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
