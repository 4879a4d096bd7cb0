"""Write simulated scenarios in DeepAccident's on-disk format.

ccot simulate out_dir=DIR num_scenarios=N seed=S [image.width=1600 image.height=900 overwrite=true ...]

All five agents are written by default (the four vehicles and the infrastructure rig), as in the
real dataset; agents=[ego_vehicle] writes only the one ccot build reads by default.

num_scenarios counts scenario folders: accident/normal twins share a name, so there are
ceil(N/2) pairs (an odd N leaves the last pair without its normal twin). The root gets the flat
layout <out_dir>/<scenario_type>/..., train.txt/val.txt/test.txt (twins in one split) and
sim_manifest.json. Same seed and config give byte-identical files.
"""

from __future__ import annotations

import time

from omegaconf import DictConfig

from ccot.config import ConfigError
from ccot.sim.api import simulate
from ccot.sim.config import parse_simulate_config


def run(cfg: DictConfig) -> int:
    """Write num_scenarios DeepAccident-format scenario folders (accident/normal twins) to out_dir.

    num_scenarios counts folders: ceil(N/2) pairs, the last without its normal twin when N is odd.
    A non-empty out_dir is refused unless overwrite=true. Same seed and config, same bytes.
    """
    sim_cfg, runner = parse_simulate_config(cfg)  # ConfigError naming the key for overwrite=no, num_scenarios=0, ...
    if not runner.out_dir:
        raise ConfigError("out_dir is required: the DeepAccident root to write (out_dir=DIR)")
    start = time.perf_counter()
    scenarios = simulate(runner.out_dir, cfg=sim_cfg, overwrite=runner.overwrite, num_workers=runner.num_workers,
                         progress=runner.progress)
    elapsed = time.perf_counter() - start
    frames = sum(int(s.frames[-1]) for s in scenarios)
    by_split = {sp: sum(s.split == sp for s in scenarios) for sp in ("train", "val", "test")}
    print(f"wrote {len(scenarios)} scenario folders ({frames} frames, agents {', '.join(sim_cfg.agents)}) "
          f"to {runner.out_dir} in {elapsed:.1f} s; splits {by_split}")
    return 0
