"""``simulate``: write a whole DeepAccident-format root (flat layout) and return its ground truth."""

from __future__ import annotations

import json
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ccot import __version__
from ccot.outputs import stage_output
from ccot.sim.config import SimConfig
from ccot.sim.scenario import plan_pair
from ccot.sim.truth import SimulatedScenario
from ccot.sim.writer import write_twin

SPLITS = ("train", "val", "test")
MANIFEST = "sim_manifest.json"
_OWN_ENTRY = re.compile(r"^(type\d+_subtype\d+_(accident|normal)|train\.txt|val\.txt|test\.txt|sim_manifest\.json)$")
_SPLIT_STREAM = 999_999_937  # spawn key of the split shuffle, apart from the per-pair streams


def assign_splits(num_pairs: int, seed: int, ratios: tuple[float, float, float] = (0.7, 0.15, 0.15)) -> list[str]:
    """Split of each pair (twins share it), deterministic in ``seed``.

    Counts follow ``ratios``; every split with a positive ratio gets at least one pair when there
    are enough pairs (train first, then val, then test).
    """
    r = np.asarray(ratios, dtype=np.float64) / float(np.sum(ratios))
    counts = np.floor(r * num_pairs + 0.5).astype(int)
    wanted = [i for i in range(3) if r[i] > 0]
    if num_pairs >= len(wanted):
        for i in wanted:
            if counts[i] == 0:
                counts[i] = 1
    else:
        counts[:] = 0
        for i in wanted[:num_pairs]:
            counts[i] = 1
    while counts.sum() > num_pairs:  # take the excess from the largest split
        counts[int(np.argmax(counts))] -= 1
    counts[wanted[0]] += num_pairs - counts.sum()
    labels = [s for s, c in zip(SPLITS, counts, strict=True) for _ in range(c)]
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_SPLIT_STREAM,)))
    return [labels[i] for i in rng.permutation(num_pairs)]


def _simulate_pair(args: tuple[SimConfig, int, str, str]) -> list[SimulatedScenario]:
    cfg, index, split, root = args
    plan = plan_pair(cfg, index)
    twins = ["accident"] if 2 * index + 1 == cfg.num_scenarios else ["accident", "normal"]
    return [write_twin(plan, twin, Path(root), cfg, split) for twin in twins]


def simulate(out_dir: Path | str, num_scenarios: int | None = None, seed: int | None = None,
             cfg: SimConfig | None = None, overwrite: bool = False, num_workers: int = 1,
             progress: bool = True) -> list[SimulatedScenario]:
    """Write ``num_scenarios`` scenario folders under ``out_dir`` and return their ground truth.

    Args:
        out_dir: the DeepAccident root to write (flat layout: ``<out_dir>/<scenario_type>/...``).
        num_scenarios: scenario folders in total; accident/normal twins come in pairs, so there
            are ceil(N / 2) pairs and, when N is odd, the last pair has only its accident.
            Overrides ``cfg.num_scenarios``.
        seed: overrides ``cfg.seed``; pair ``i`` draws from ``SeedSequence([seed, i])``.
        cfg: the rest of the settings (defaults: :class:`SimConfig`).
        overwrite: allow a non-empty ``out_dir`` (the simulator's own folders there are replaced).
        num_workers: processes writing pairs in parallel (the files do not depend on it).
        progress: show a tqdm bar over scenario folders.

    Returns:
        One :class:`SimulatedScenario` per folder written, in pair order (accident, then normal).
    """
    base = cfg or SimConfig()
    changes = {}
    if num_scenarios is not None:
        changes["num_scenarios"] = int(num_scenarios)
    if seed is not None:
        changes["seed"] = int(seed)
    if changes:
        from dataclasses import replace

        base = replace(base, **changes)
    cfg = base
    root = Path(out_dir)
    with stage_output(root, overwrite=overwrite, stage="simulate", owns=lambda name: bool(_OWN_ENTRY.match(name))) as tmp:
        splits = assign_splits(cfg.num_pairs, cfg.seed, cfg.split_ratios)
        jobs = [(cfg, i, splits[i], str(tmp)) for i in range(cfg.num_pairs)]
        results: list[SimulatedScenario] = []
        bar = tqdm(total=cfg.num_scenarios, desc="simulate", unit="scenario", disable=not progress)
        if num_workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(max_workers=num_workers) as pool:
                for out in pool.map(_simulate_pair, jobs):
                    results += out
                    bar.update(len(out))
        else:
            for job in jobs:
                out = _simulate_pair(job)
                results += out
                bar.update(len(out))
        bar.close()
        write_split_files(tmp, results)
        manifest = {
            "generator": f"ccot.sim {__version__}",
            "seed": cfg.seed,
            "num_scenarios": cfg.num_scenarios,
            "image": [cfg.image_width, cfg.image_height],
            "agents": list(cfg.agents),
            "scenarios": [{"type": s.scenario_type, "name": s.name, "split": s.split, "frames": int(s.frames[-1]),
                           "trajectory_class": s.trajectory_class} for s in results],
        }
        (tmp / MANIFEST).write_bytes((json.dumps(manifest, indent=1) + "\n").encode())
    for s in results:  # written aside, published into root
        s.type_dir = root / s.scenario_type
    return results


def write_split_files(root: Path, scenarios: list[SimulatedScenario]) -> None:
    """``train.txt val.txt test.txt`` at the root: ``<scenario_type> <scenario_name>`` lines."""
    for split in SPLITS:
        lines = sorted(f"{s.scenario_type} {s.name}" for s in scenarios if s.split == split)
        (root / f"{split}.txt").write_bytes("".join(line + "\n" for line in lines).encode())
