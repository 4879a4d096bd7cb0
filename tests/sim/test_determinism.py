"""Same seed and config: byte-identical files; another seed: other files."""

from __future__ import annotations

from pathlib import Path

from ccot.sim import SimConfig, simulate
from tests.sim.conftest import SMALL


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    cfg = SimConfig(**SMALL, agents=("ego_vehicle", "infrastructure"),  # a vehicle and the fixed rig,
                    accident_frames_min=30, accident_frames_max=50, normal_frames_min=30, normal_frames_max=50)
    simulate(tmp_path / "a", num_scenarios=2, seed=3, cfg=cfg, progress=False)
    simulate(tmp_path / "b", num_scenarios=2, seed=3, cfg=cfg, progress=False, num_workers=2)
    simulate(tmp_path / "c", num_scenarios=2, seed=4, cfg=cfg, progress=False)
    a, b, c = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert len(a) > 100
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    assert a != c
