"""Benchmark `ccot build`: windows/s for labelling alone and for the whole build, at several sizes.

    python scripts/bench_build.py [--sizes 50 100 200]

For each size: simulate that many scenarios, then time (a) the whole build (loading, labelling,
prompt building, writing), (b) loading alone (label parsing and calibration), (c) labelling alone
(`label_window` on already-loaded scenarios, one core), and report peak memory.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

from ccot.config import compose
from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario
from ccot.labels.build import build_dataset
from ccot.labels.labeller import LabellerConfig, label_window
from ccot.labels.windows import analysis_frames


def bench(size: int, tmp: Path, seed: int) -> None:
    from ccot.sim.cli import run as simulate

    root = tmp / f"sim{size}"
    simulate(compose("simulate", [f"out_dir={root}", f"num_scenarios={size}", f"seed={seed}", "progress=false",
                                  "num_workers=2"]))
    cfg = compose("build", [f"data_root={root}", f"out_dir={tmp / f'out{size}'}", "progress=false"])
    t0 = time.perf_counter()
    manifest = build_dataset(cfg, progress=False)
    t_build = time.perf_counter() - t0
    # Peak memory in a second build: tracemalloc slows allocation, so it stays out of the timing.
    tracemalloc.start()
    build_dataset(compose("build", [f"data_root={root}", f"out_dir={tmp / f'mem{size}'}", "progress=false"]),
                  progress=False)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    windows = manifest["counts"]["total"]["windows"]

    t0 = time.perf_counter()
    scenarios = [load_scenario(r, LoaderConfig()) for r in discover_scenarios(root)]
    t_load = time.perf_counter() - t0
    lab = LabellerConfig.from_cfg(cfg.labeller)
    jobs = [(sc, i) for sc in scenarios for i in analysis_frames(sc, lab.window)[0]]
    t0 = time.perf_counter()
    for sc, i in jobs:
        label_window(sc, i, lab)
    t_label = time.perf_counter() - t0
    print(f"{size:>4} scenarios  {windows:>5} windows | build {t_build:6.2f} s = {windows / t_build:6.0f} windows/s | "
          f"loading {t_load:5.2f} s ({100 * t_load / t_build:4.1f} % of build) | labelling alone "
          f"{len(jobs) / t_label:6.0f} windows/s | peak traced {peak / 2**20:6.1f} MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            bench(size, Path(tmp), args.seed)
    print(f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
