"""Benchmark `ccot closed-loop`: scenarios per minute of the model-free policies, cameras rendered or not.

    .venv/bin/python scripts/bench_closed_loop.py [--scenarios 20] [--seed 0] [--policies oracle constant_velocity]
                                                  [--animation] [--cores 1]

Simulates a fresh root (ego view, 320x180 images), then for each policy runs the whole closed loop
twice on one core (``--cores``; OMP/MKL threads pinned to it too): with ``render.enabled=false``
(what these policies need) and with the front cameras rendered on the fly at every frame a window
shows (what a model needs). The time covers everything ``ccot closed-loop`` does for the scenarios
(regenerating their plans from the manifest, the loop, labelling every replanning step, metrics,
files); GIFs are off unless ``--animation``. Prints scenarios/min and each run's collision rates.
"""

from __future__ import annotations

import argparse
import os
import sys


def _pin(cores: int) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        os.environ[var] = str(cores)
    if hasattr(os, "sched_setaffinity"):
        available = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, set(available[:cores]))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=20, help="scenario folders to simulate (accident/normal twins)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policies", nargs="+", default=["oracle", "constant_velocity"])
    ap.add_argument("--animation", action="store_true", help="also write the GIFs (off by default)")
    ap.add_argument("--cores", type=int, default=1)
    args = ap.parse_args(argv)
    _pin(args.cores)

    import tempfile
    import time
    from pathlib import Path

    from ccot.closedloop.config import ClosedLoopConfig
    from ccot.closedloop.runner import run_closed_loop
    from ccot.config import compose, to_container
    from ccot.sim import SimConfig, simulate

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "sim"
        t0 = time.perf_counter()
        simulate(root, num_scenarios=args.scenarios, seed=args.seed, cfg=SimConfig(agents=("ego_vehicle",)), progress=False)
        print(f"simulated {args.scenarios} scenarios (seed {args.seed}, 320x180) in {time.perf_counter() - t0:.1f} s; "
              f"closed loop on {args.cores} core(s), GIFs {'on' if args.animation else 'off'}")
        for policy in args.policies:
            for render in (False, True):
                cfg = compose("closed_loop", [f"data_root={root}", f"policy={policy}", f"out_dir={Path(tmp) / f'{policy}-{render}'}",
                                              "progress=false", f"render.enabled={str(render).lower()}",
                                              f"animation.enabled={str(args.animation).lower()}"])
                c = ClosedLoopConfig.from_cfg(cfg)
                t0 = time.perf_counter()
                summary = run_closed_loop(c, resolved=to_container(cfg))
                elapsed = time.perf_counter() - t0
                g = summary["groups"]
                print(f"{policy:>18}  rendering {'on ' if render else 'off'}: {summary['scenarios']} scenarios in "
                      f"{elapsed:6.1f} s = {60 * summary['scenarios'] / elapsed:6.1f} scenarios/min   (collisions: "
                      f"accident {100 * g['accident']['collision_rate']:.0f} %, normal {100 * g['normal']['collision_rate']:.0f} %; "
                      f"NCAP {g['accident']['ncap_score']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
