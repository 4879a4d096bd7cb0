"""Benchmark the DeepAccident loader: frames/s and label rows/s over a simulated set, with peak memory.

    python scripts/bench_load.py [--scenarios 100] [--data DIR] [--agent ego_vehicle] [--repeats 3]

Simulates the set first (into a temporary folder) unless --data points at an existing root.
Loading reads meta, label files and calibration pickles (tracks only; no image is opened).
The figure is the best of --repeats passes (the files are in the page cache after the first),
so that other work on a shared machine disturbs it less. It also prints where a pass's time goes:
the calibration pickles (``load_calibration_stack``), the label files (``parse_label_files``) and
the rest (meta file, frame listing, tracks, velocities, image paths).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

from ccot.data.calib import load_calibration_stack
from ccot.data.deepaccident import (
    LoaderConfig,
    discover_scenarios,
    list_label_frames,
    load_scenario,
    parse_label_files,
)
from ccot.data.types import AGENTS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=100)
    ap.add_argument("--data", type=Path, default=None, help="an existing DeepAccident root (skips simulation)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--agent", default="ego_vehicle", choices=AGENTS, help="the viewing agent whose files are read")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes; the best is reported")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data
        if root is None:
            from ccot.config import compose
            from ccot.sim.cli import run as simulate

            root = Path(tmp) / "sim"
            t0 = time.perf_counter()
            simulate(compose("simulate", [f"out_dir={root}", f"num_scenarios={args.scenarios}", f"seed={args.seed}",
                                          "progress=false", "num_workers=2", f"agents=[{args.agent}]"]))
            print(f"simulated {args.scenarios} scenarios in {time.perf_counter() - t0:.1f} s")
        refs = discover_scenarios(root, args.agent)
        cfg = LoaderConfig(agent=args.agent)
        dt = float("inf")
        for _ in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            frames = rows = actors = 0
            for ref in refs:
                sc = load_scenario(ref, cfg)
                frames += sc.num_frames
                rows += int(sc.actors.present.sum()) + sc.num_frames  # object rows + self rows
                actors += len(sc.actors)
            dt = min(dt, time.perf_counter() - t0)
        # Where the time goes: the two file readers on their own, best of the same number of passes.
        t_calib = t_labels = float("inf")
        recordings = []
        for ref in refs:
            numbers, label_paths = list_label_frames(ref, args.agent, cfg.min_frames)
            calib_dir = ref.agent_dir(args.agent) / "calib" / ref.name
            recordings.append((label_paths, [calib_dir / f"{ref.name}_{n:03d}.pkl" for n in numbers.tolist()]))
        for _ in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            for _, calib_paths in recordings:
                load_calibration_stack(calib_paths, cfg.cameras)
            t1 = time.perf_counter()
            for label_paths, _ in recordings:
                parse_label_files(label_paths)
            t_calib, t_labels = min(t_calib, t1 - t0), min(t_labels, time.perf_counter() - t1)
        # Peak memory in a separate pass: tracemalloc slows allocation, so it stays out of the timing.
        tracemalloc.start()
        for ref in refs:
            load_scenario(ref, cfg)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    us = 1e6 / frames
    print(f"loaded {len(refs)} scenarios ({frames} frames, {rows} label rows, {actors} actor tracks) as {args.agent} "
          f"in {dt:.2f} s (best of {max(1, args.repeats)})")
    print(f"  {frames / dt:,.0f} frames/s   {rows / dt:,.0f} label rows/s   {len(refs) / dt:.1f} scenarios/s")
    print(f"  per frame: {dt * us:.0f} us = calibration pickles {t_calib * us:.0f} + label files {t_labels * us:.0f} "
          f"+ the rest (meta, listing, tracks, velocities, image paths) {max(0.0, dt - t_calib - t_labels) * us:.0f}")
    print(f"  peak traced Python memory while loading (one scenario at a time) {peak / 2**20:.1f} MiB; process max RSS {rss:.0f} MiB")


if __name__ == "__main__":
    main()
