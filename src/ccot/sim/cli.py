"""Write simulated scenarios in DeepAccident's on-disk format.

ccot simulate out_dir=DIR num_scenarios=N seed=S [image.width=1600 image.height=900 overwrite=true ...]

num_scenarios counts scenario folders: accident/normal twins share a name, so there are
ceil(N/2) pairs (an odd N leaves the last pair without its normal twin). The root gets the flat
layout <out_dir>/<scenario_type>/..., train.txt/val.txt/test.txt (twins in one split) and
sim_manifest.json. Same seed and config give byte-identical files.
"""

from __future__ import annotations

import time

from omegaconf import DictConfig

from ccot.sim.api import simulate
from ccot.sim.config import SimConfig


def run(cfg: DictConfig) -> int:
    """Write num_scenarios DeepAccident-format scenario folders (accident/normal twins) to out_dir.

    num_scenarios counts folders: ceil(N/2) pairs, the last without its normal twin when N is odd.
    A non-empty out_dir is refused unless overwrite=true. Same seed and config, same bytes.
    """
    sim_cfg = SimConfig.from_cfg(cfg)
    start = time.perf_counter()
    scenarios = simulate(cfg.out_dir, cfg=sim_cfg, overwrite=bool(cfg.get("overwrite", False)),
                         num_workers=int(cfg.get("num_workers", 1)), progress=bool(cfg.get("progress", True)))
    elapsed = time.perf_counter() - start
    frames = sum(int(s.frames[-1]) for s in scenarios)
    by_split = {sp: sum(s.split == sp for s in scenarios) for sp in ("train", "val", "test")}
    print(f"wrote {len(scenarios)} scenario folders ({frames} frames, agents {', '.join(sim_cfg.agents)}) "
          f"to {cfg.out_dir} in {elapsed:.1f} s; splits {by_split}")
    return 0
