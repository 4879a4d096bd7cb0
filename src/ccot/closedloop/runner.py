"""``ccot closed-loop``: drive every simulated scenario again with the ego under a policy's control.

    ccot closed-loop data_root=SIM policy=oracle out_dir=OUT
    ccot closed-loop data_root=SIM policy=constant_velocity render.enabled=false out_dir=OUT
    ccot closed-loop data_root=SIM policy=model model.adapter=outputs/train/full out_dir=OUT
    ccot closed-loop data_root=SIM policy=expert agents=log_replay out_dir=OUT

Each scenario of the simulated root is regenerated from its definition (``sim_manifest.json``);
the policy takes over at ``episode.start_s`` and replans every 0.5 s from the record of the current
state; the ego tracks its plan at 10 Hz (docs/closed-loop.md). Scenarios run in lockstep batches of
``batch_scenarios`` (a model's queries are batched over them). Outputs under ``out_dir``:

- ``per_scenario.jsonl``: every metric of every scenario (in the manifest's order);
- ``summary.json``: ``policy``, ``scenarios``, ``groups`` (accident / normal / all), the groups by
  trajectory class, and the protocol card (``protocol``: everything needed to reproduce the run);
- ``closed_loop.md`` / ``.tex`` / ``.csv``: the closed-loop table of this run;
- ``animations/<scenario_type>__<name>.gif``: the bird's-eye view with the plan at each step;
- ``episodes/<scenario_type>/<name>.json``: each scenario's metrics and trace (written when its batch
  finishes; a rerun with the same config resumes after the last finished batch);
- ``images/``: the cameras rendered on the fly; ``generations.jsonl``: a model's answers (by record id);
- ``closed_loop.log``: wall times (the only file that differs between two identical runs).

The folder follows ``ccot.outputs``' policy: one writer at a time (the lock), a symlinked
``out_dir`` followed, and ``overwrite=true`` keeps the previous run in ``.<name>.replaced`` beside
the folder until the new run has written its summary (:class:`ccot.outputs.Replacement`): a run that
fails puts it back at once, a killed one leaves it aside and the next ``ccot closed-loop`` on the
folder puts it back before anything else. Every file name built from a scenario's type and name
goes through :func:`ccot.outputs.output_path` (one safe segment, inside ``out_dir``).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from ccot import __version__
from ccot.closedloop.animation import write_animation, write_index
from ccot.closedloop.config import ClosedLoopConfig
from ccot.closedloop.metrics import episode_metrics, summarize
from ccot.closedloop.observe import Observer
from ccot.closedloop.policies import Policy, claim_model_generations, make_policy, read_plan
from ccot.closedloop.scenarios import ScenarioSpec, load_specs, read_manifest
from ccot.closedloop.world import EpisodeTrace, World
from ccot.config import config_hash
from ccot.constants import DT_S, HORIZON_S, NUM_WAYPOINTS, WAYPOINT_TIMES_S
from ccot.labels.labeller import LabellerConfig
from ccot.outputs import OutputDirError, Replacement, main_process_lock, output_dir, output_path
from ccot.tables.closed_loop import markdown, write_closed_loop_tables

log = logging.getLogger(__name__)
OWN_ENTRIES = ("run.json", "episodes", "animations", "images", "per_scenario.jsonl", "summary.json", "closed_loop.md",
               "closed_loop.tex", "closed_loop.csv", "generations.jsonl", "generations.jsonl.stamp.json",
               "closed_loop.log")
RUN_KEYS = ("overwrite", "progress", "out_dir")  # how and where it runs, not what it computes


class ClosedLoopOutputError(OutputDirError):
    """An output folder the run may not write (the message says why and what to do)."""


def oracle_labeller(cfg: ClosedLoopConfig) -> LabellerConfig:
    """The labeller of the records (and so of the oracle's tree): ``cfg.labeller``, its followers
    reacting exactly when the closed loop's do (``agents=reactive`` <-> ``reactive=idm``)."""
    import dataclasses

    lab = LabellerConfig.from_cfg(cfg.labeller)
    if lab.mode == "rollout":
        lab = dataclasses.replace(lab, reactive="idm" if cfg.agents == "reactive" else "none")
    return lab


# ----------------------------------------------------------------------------------------------
# One batch of scenarios in lockstep


def run_batch(specs: Sequence[ScenarioSpec], policy: Policy, cfg: ClosedLoopConfig, labeller: LabellerConfig,
              out_dir: Path | None) -> tuple[list[EpisodeTrace], dict[str, float]]:
    """Drive ``specs`` together until every episode has ended; returns their traces and timings [s]."""
    world = World(list(specs), cfg, labeller, replay_ego=policy.replays_log)
    observer = Observer(world, cfg, labeller, out_dir)
    timing = {"observe_s": 0.0, "policy_s": 0.0, "step_s": 0.0}
    variant = policy.variant
    while not world.done():
        if world.replanning():
            rows = world.rows()
            t0 = time.perf_counter()
            world.update_followers(rows)
            if policy.replays_log:
                world.log_replay_plans(rows)
            else:
                records = observer.records(rows, with_labels=policy.needs_labels)
                t1 = time.perf_counter()
                answers = policy.answer(records)
                t2 = time.perf_counter()
                if len(answers) != len(records):
                    raise RuntimeError(f"policy {policy.name} gave {len(answers)} answers for {len(records)} records")
                waypoints = np.zeros((rows.size, NUM_WAYPOINTS, 2))
                status, reasons = [], []
                for j, ans in enumerate(answers):
                    wp, why = read_plan(ans, variant, cfg.max_plan_extent_m)
                    if wp is None:
                        status.append("unparseable")
                        reasons.append(why)
                    else:
                        waypoints[j] = wp
                        status.append("ok")
                        reasons.append(None)
                world.set_plans(rows, waypoints, status, reasons)
                timing["observe_s"] += t1 - t0
                timing["policy_s"] += t2 - t1
        t3 = time.perf_counter()
        world.step()
        timing["step_s"] += time.perf_counter() - t3
    timing["rendered_frames"] = float(observer.rendered_frames)
    return world.traces(), timing


# ----------------------------------------------------------------------------------------------
# Files


def _r(a: np.ndarray, nd: int = 3) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def trace_json(trace: EpisodeTrace) -> dict[str, Any]:
    """An episode's trace as JSON (metres, radians, m/s; 3 decimals; frames 0-based)."""
    return {
        "start_frame": trace.start_frame, "last_frame": trace.last_frame, "planned_frames": trace.planned_frames,
        "dt_s": DT_S,
        "ego": {"size_m": _r(trace.ego_size), "xy": _r(trace.ego_xy), "yaw": _r(trace.ego_yaw), "speed": _r(trace.ego_speed)},
        "actors": [{"id": int(trace.actor_ids[n]), "role": trace.actor_roles[n], "category": trace.actor_categories[n],
                    "size_m": _r(trace.actor_sizes[n]), "static": bool(trace.actor_static[n]),
                    "xy": _r(trace.actor_xy[n]), "yaw": _r(trace.actor_yaw[n])} for n in range(len(trace.actor_ids))],
        "plans": [{"frame": p.frame, "status": p.status, "reason": p.reason, "waypoints_world": _r(p.waypoints_world)}
                  for p in trace.plans],
        "collision": None if trace.collision is None else {
            k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(trace.collision).items()},
        "reactive_since_frame": {str(k): v for k, v in sorted(trace.reactive.items())},
    }


def episode_path(out: Path, spec: ScenarioSpec) -> Path:
    """``out/episodes/<scenario_type>/<name>.json``, each part checked (a type from data never leaves ``out``)."""
    return output_path(out, "episodes", spec.scenario_type, f"{spec.name}.json", what=f"scenario {spec.key!r}")


def animation_path(out: Path, spec: ScenarioSpec) -> Path:
    return output_path(out, "animations", f"{spec.scenario_type}__{spec.name}.gif", what=f"scenario {spec.key!r}")


def check_specs(specs: Sequence[ScenarioSpec], out: Path) -> None:
    """Every spec names its own files inside ``out`` (types and names are safe segments, no two alike).

    Raises:
        ValueError: a spec whose type or name cannot name a file, or two specs sharing a file.
    """
    twice = sorted(k for k, n in Counter(s.key for s in specs).items() if n > 1)
    if twice:
        raise ValueError(f"scenarios {twice} are listed twice; each scenario is driven once")
    seen: dict[str, str] = {}
    for spec in specs:
        for path in (episode_path(out, spec), animation_path(out, spec)):
            other = seen.setdefault(str(path).casefold(), spec.key)
            if other != spec.key:
                raise ValueError(f"scenarios {other!r} and {spec.key!r} would write the same file {path}")


def _write_json(path: Path, obj: Any, indent: int | None = 1) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=indent, ensure_ascii=False, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(path)


def prepare_out_dir(out: Path, run_card: dict[str, Any], overwrite: bool) -> bool:
    """Make ``out`` ready; returns whether an earlier run with the same config is resumed.

    A folder holding a run of the same config (``run.json``'s ``config_hash``) is resumed; any
    other non-empty folder is refused unless ``overwrite=true``, whose caller has moved what
    ``ccot closed-loop`` writes (:data:`OWN_ENTRIES`) aside first (only foreign files are left).
    """
    if out.exists() and not out.is_dir():
        raise ClosedLoopOutputError(f"out_dir={out} exists and is not a folder")
    run_file = out / "run.json"
    if out.is_dir() and any(out.iterdir()):
        if overwrite:
            left = [n for n in OWN_ENTRIES if (out / n).exists()]
            if left:  # the caller moves them aside (Replacement): never removed here
                raise ClosedLoopOutputError(f"out_dir={out}: {left} were not set aside before overwriting")
        else:
            if not run_file.is_file():
                raise ClosedLoopOutputError(f"out_dir={out} is not empty and holds no closed-loop run; pass "
                                            "overwrite=true to replace what ccot closed-loop writes there, or choose another out_dir")
            old = json.loads(run_file.read_text(encoding="utf-8"))
            if old.get("config_hash") != run_card["config_hash"]:
                raise ClosedLoopOutputError(f"out_dir={out} holds a closed-loop run of another config (hash "
                                            f"{old.get('config_hash')} != {run_card['config_hash']}); pass overwrite=true "
                                            "to start afresh, or choose another out_dir")
            return True
    out.mkdir(parents=True, exist_ok=True)
    _write_json(run_file, run_card)
    return False


# ----------------------------------------------------------------------------------------------
# The protocol card


def protocol_card(cfg: ClosedLoopConfig, resolved: dict[str, Any], labeller: LabellerConfig, policy: Policy,
                  manifest: dict[str, Any] | None, specs: Sequence[ScenarioSpec]) -> dict[str, Any]:
    """Everything that defines the numbers of a run (no paths of the output, no times)."""
    lab_cfg = asdict(labeller)
    return {
        "benchmark": "ccot closed loop (simulated DeepAccident-format scenes)",
        "ccot_version": __version__,
        "config_hash": config_hash(resolved),
        "data": {
            "data_root": cfg.data_root,
            "sim_generator": (manifest or {}).get("generator"),
            "sim_seed": specs[0].sim.seed if specs else None,
            "sim_num_scenarios": (manifest or {}).get("num_scenarios"),
            "sim_overrides": dict(cfg.sim),
            "selection": cfg.scenarios.model_dump(),
            "scenarios": len(specs),
            "accident_scenarios": sum(s.is_accident for s in specs),
            "normal_scenarios": sum(not s.is_accident for s in specs),
        },
        "policy": policy.describe(),
        "loop": {
            "step_s": DT_S,
            "replan_period_s": cfg.episode.replan_period_s,
            "control_start_s": cfg.episode.start_s,
            "plan": f"{NUM_WAYPOINTS} waypoints at {list(WAYPOINT_TIMES_S)} s, ego frame at the replanning time",
            "horizon_s": HORIZON_S,
            "episode": "the recording, plus accident_extra_s / normal_extra_s; a collision ends it"
            if cfg.episode.stop_at_collision else "the recording, plus accident_extra_s / normal_extra_s",
            "accident_extra_s": cfg.episode.accident_extra_s,
            "normal_extra_s": cfg.episode.normal_extra_s,
            "unparseable_answer": "the previous plan stays in force (before the first answer: constant velocity "
                                  "straight ahead); counted per scenario",
            "max_plan_extent_m": cfg.max_plan_extent_m,
            "batch_scenarios": cfg.batch_scenarios,
        },
        "observation": {
            "record": "the dataset record of the current state (docs/records.md): inputs block + messages"
                      + ("; rule-based policies also get target and labels (the labeller on the ground truth)"
                         if policy.needs_labels else ""),
            "history_s": labeller.window.history_s,
            "cameras": list(labeller.window.cameras) if cfg.render.enabled else [],
            "camera_period_s": labeller.window.camera_period_s,
            "images": "off" if not cfg.render.enabled else
            f"{cfg.render.width or (specs[0].sim.image_width if specs else None)}x"
            f"{cfg.render.height or (specs[0].sim.image_height if specs else None)} rendered on the fly",
        },
        "agents": {
            "mode": cfg.agents,
            "accident_partner": "scripted (keeps its motion)",
            "followers": "IDM along their own scripted path behind the ego (the labeller's follower rule and IDM)"
            if cfg.agents == "reactive" else "log replay",
            "others": "log replay (their script)",
            "idm": asdict(labeller.idm),
            "follower_rule": asdict(labeller.follower),
        },
        "ego_model": {"vehicle": cfg.vehicle.model_dump(), "controller": cfg.controller.model_dump(),
                      "model": "kinematic bicycle (rear axle), exact integration at 0.1 s; pure pursuit + PD on station"},
        "collision": {"rule": "ego box vs every actor box throughout each 0.1 s step (ccot.geometry.swept_contacts: continuous, touching counts)",
                      "at_fault": "nuPlan: stopped ego never; stopped actor yes; actor behind the rear axle no; the ego's "
                                  "front edge in the actor yes; side hits only where the ego straddles lanes"},
        "metrics": {**cfg.metrics.model_dump(),
                    "ncap": "5 without collision, else 4 max(0, 1 - v_i / v_ref); v_i = |relative velocity| at impact, "
                            "v_ref = the expert's (log replay) impact speed; 0 where the expert does not collide",
                    "progress": "route distance covered / the expert script's over the planned episode"},
        "labeller": {"config": lab_cfg, "hash": config_hash(lab_cfg)},
    }


# ----------------------------------------------------------------------------------------------
# The run


def run_closed_loop(cfg: ClosedLoopConfig, *, resolved: dict[str, Any] | None = None, specs: list[ScenarioSpec] | None = None,
                    policy: Policy | None = None) -> dict[str, Any]:
    """Run (or resume) the closed loop of ``cfg``; returns the summary (also written).

    Args:
        resolved: the composed config as a dict (its hash identifies the run); default: ``cfg`` itself.
        specs: scenarios to drive instead of the root's (tests, hand-built scenes).
        policy: a policy object instead of ``cfg.policy`` (tests).
    """
    labeller = oracle_labeller(cfg)
    manifest = read_manifest(cfg.data_root) if specs is None else None
    specs = load_specs(cfg.data_root, cfg.scenarios, cfg.sim) if specs is None else specs
    if not specs:
        raise ValueError(f"no scenario of {cfg.data_root} matches scenarios={cfg.scenarios.model_dump()}")
    out = output_dir(cfg.out_dir)  # a symlinked out_dir: its target (the link stays)
    check_specs(specs, out)
    base = {k: v for k, v in (resolved or cfg.model_dump()).items() if k not in RUN_KEYS}
    with main_process_lock(out, "closed-loop"):  # restores what a killed overwrite=true left aside, first
        policy = policy or make_policy(cfg, out)
        card = protocol_card(cfg, base, labeller, policy, manifest, specs)
        replacement = None
        if cfg.overwrite and out.is_dir() and any((out / n).exists() for n in OWN_ENTRIES):
            replacement = Replacement(out, list(OWN_ENTRIES), "closed-loop")
            print(f"overwrite: the previous run of {out} is kept in {replacement.aside} until this run finishes")
        try:
            summary, elapsed, done = _run(cfg, out, base, card, specs, policy, labeller)
        except BaseException:
            if replacement is not None:
                replacement.restore()
                print(f"closed-loop failed: the previous run of {out} was put back", file=sys.stderr)
            raise
        if replacement is not None:
            replacement.commit()
    summary["_timing"] = {"elapsed_s": elapsed, "scenarios_run": done}
    return summary


def _run(cfg: ClosedLoopConfig, out: Path, base: dict[str, Any], card: dict[str, Any], specs: list[ScenarioSpec],
         policy: Policy, labeller: LabellerConfig) -> tuple[dict[str, Any], float, int]:
    """The run itself, in ``out`` (locked, the old run set aside): the batches to go, then the summary files."""
    from tqdm import tqdm

    resumed = prepare_out_dir(out, {"config_hash": card["config_hash"], "config": base, "protocol": card}, cfg.overwrite)
    if cfg.policy == "model":
        claim_model_generations(cfg.model, out / "generations.jsonl")
    batches = [specs[i : i + cfg.batch_scenarios] for i in range(0, len(specs), cfg.batch_scenarios)]
    todo = [bt for bt in batches if not all(episode_path(out, s).is_file() for s in bt)]
    log_lines = [f"{time.strftime('%Y-%m-%d %H:%M:%S')} ccot closed-loop policy={cfg.policy} agents={cfg.agents} "
                 f"{len(specs)} scenarios in {len(batches)} batches" + (f", resuming: {len(todo)} to go" if resumed else "")]
    bar = tqdm(total=len(specs), initial=len(specs) - sum(len(b) for b in todo), desc=f"closed-loop {cfg.policy}",
               unit="scenario", disable=not cfg.progress)
    t_start = time.perf_counter()
    for bt in todo:
        t0 = time.perf_counter()
        traces, timing = run_batch(bt, policy, cfg, labeller, out)
        for trace in traces:
            metrics = episode_metrics(trace, cfg.metrics)
            metrics = {"policy": cfg.row_label, "agents": cfg.agents, **metrics}
            if cfg.animation.enabled:
                write_animation(trace, cfg.animation, f"{cfg.row_label}", animation_path(out, trace.spec))
            _write_json(episode_path(out, trace.spec), {"metrics": metrics, "trace": trace_json(trace)}, indent=None)
        bar.update(len(bt))
        log_lines.append(f"batch of {len(bt)}: {time.perf_counter() - t0:.2f} s wall ("
                         + ", ".join(f"{k} {v:.2f}" for k, v in timing.items()) + ")")
    bar.close()
    elapsed = time.perf_counter() - t_start
    done = sum(len(b) for b in todo)
    if done:
        log_lines.append(f"{done} scenarios in {elapsed:.2f} s: {60.0 * done / max(elapsed, 1e-9):.1f} scenarios/min")
    rows = [json.loads(episode_path(out, s).read_text(encoding="utf-8"))["metrics"] for s in specs]
    with open(out / "per_scenario.jsonl", "w", encoding="utf-8") as fh:
        for row in rows:
            fh.write(json.dumps(row, ensure_ascii=False, allow_nan=False) + "\n")
    summary = {"policy": cfg.policy, "label": cfg.row_label, "agents": cfg.agents, "scenarios": len(rows),
               **summarize(rows), "protocol": card}
    _write_json(out / "summary.json", summary, indent=2)
    write_closed_loop_tables([(cfg.row_label, summary)], out)
    if cfg.animation.enabled:
        write_index(out, rows, f"ccot closed-loop: {cfg.row_label} ({cfg.agents} agents)")
    with open(out / "closed_loop.log", "a", encoding="utf-8") as fh:
        fh.write("\n".join(log_lines) + "\n")
    return summary, elapsed, done


def run(cfg: DictConfig) -> int:
    """Closed-loop evaluation in the simulator: the policy drives, the accident partner keeps its script.

    data_root=SIM (a `ccot simulate` root) policy=expert|constant_velocity|constant_speed|expert_tracked|oracle|model|custom
    out_dir=OUT; agents=reactive|log_replay; render.enabled=false for policies without images.
    Writes per_scenario.jsonl, summary.json (with the protocol card), closed_loop.md/.tex/.csv and a GIF per scenario.
    """
    from ccot.config import to_container

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    c = ClosedLoopConfig.from_cfg(cfg)
    summary = run_closed_loop(c, resolved=to_container(cfg))
    timing = summary.pop("_timing")
    print(markdown([(c.row_label, summary)]))
    if timing["scenarios_run"]:
        print(f"{timing['scenarios_run']} scenarios in {timing['elapsed_s']:.1f} s "
              f"({60 * timing['scenarios_run'] / max(timing['elapsed_s'], 1e-9):.1f} scenarios/min)")
    print(f"wrote {Path(c.out_dir).resolve()}/{{per_scenario.jsonl,summary.json,closed_loop.md}} and "
          f"{'animations/' if c.animation.enabled else 'no animations'}")
    return 0


__all__ = ["ClosedLoopOutputError", "oracle_labeller", "prepare_out_dir", "protocol_card", "run", "run_batch",
           "run_closed_loop", "trace_json"]
