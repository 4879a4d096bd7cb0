"""Time the simulator: scenario folders per second at the default config (or given overrides).

    .venv/bin/python scripts/bench_simulate.py                      # 20 scenarios, default size
    .venv/bin/python scripts/bench_simulate.py num_scenarios=4 image.width=1600 image.height=900
    .venv/bin/python scripts/bench_simulate.py num_workers=2
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from ccot.config import compose
from ccot.sim import SimConfig, simulate


def main(argv: list[str]) -> int:
    cfg = compose("simulate", argv)
    sim_cfg = SimConfig.from_cfg(cfg)
    workers = int(cfg.get("num_workers", 1))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        scenarios = simulate(Path(tmp) / "sim", cfg=sim_cfg, num_workers=workers, progress=False)
        elapsed = time.perf_counter() - start
        files = sum(1 for p in (Path(tmp) / "sim").rglob("*") if p.is_file())
    frames = sum(len(s.frames) for s in scenarios)
    print(f"{len(scenarios)} scenarios ({frames} frames, {len(sim_cfg.agents)} agents, {files} files) at "
          f"{sim_cfg.image_width}x{sim_cfg.image_height}, {workers} worker(s): {elapsed:.1f} s, "
          f"{len(scenarios) / elapsed:.2f} scenarios/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
