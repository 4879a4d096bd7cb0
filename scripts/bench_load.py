"""Benchmark the DeepAccident loader: frames/s and label rows/s over a simulated set, with peak memory.

    python scripts/bench_load.py [--scenarios 100] [--data DIR]

Simulates the set first (into a temporary folder) unless --data points at an existing root.
Loading reads meta, label files and calibration pickles (tracks only; no image is opened).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=100)
    ap.add_argument("--data", type=Path, default=None, help="an existing DeepAccident root (skips simulation)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data
        if root is None:
            from ccot.config import compose
            from ccot.sim.cli import run as simulate

            root = Path(tmp) / "sim"
            t0 = time.perf_counter()
            simulate(compose("simulate", [f"out_dir={root}", f"num_scenarios={args.scenarios}", f"seed={args.seed}",
                                          "progress=false", "num_workers=2", "agents=[ego_vehicle]"]))
            print(f"simulated {args.scenarios} scenarios in {time.perf_counter() - t0:.1f} s")
        refs = discover_scenarios(root)
        cfg = LoaderConfig()
        t0 = time.perf_counter()
        frames = rows = actors = 0
        for ref in refs:
            sc = load_scenario(ref, cfg)
            frames += sc.num_frames
            rows += int(sc.actors.present.sum()) + sc.num_frames  # object rows + self rows
            actors += len(sc.actors)
        dt = time.perf_counter() - t0
        # Peak memory in a second pass: tracemalloc slows allocation, so it stays out of the timing.
        tracemalloc.start()
        for ref in refs:
            load_scenario(ref, cfg)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"loaded {len(refs)} scenarios ({frames} frames, {rows} label rows, {actors} actor tracks) in {dt:.2f} s")
    print(f"  {frames / dt:,.0f} frames/s   {rows / dt:,.0f} label rows/s   {len(refs) / dt:.1f} scenarios/s")
    print(f"  peak traced Python memory while loading (one scenario at a time) {peak / 2**20:.1f} MiB; process max RSS {rss:.0f} MiB")


if __name__ == "__main__":
    main()
