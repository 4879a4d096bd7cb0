"""Scan a DeepAccident root: load every scenario, record each failure with its reason.

A broken scenario is skipped only by being recorded here; the summary prints the count. This is
what ``ccot scan`` runs and what ``ccot build`` uses to read its input.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from ccot.data.deepaccident import LoaderConfig, discover_scenarios, load_scenario
from ccot.data.errors import DataError
from ccot.data.types import Scenario, ScenarioRef


@dataclass
class ScanReport:
    """What a scan found: the scenarios that loaded and the ones skipped, with reasons."""

    root: Path
    loaded: list[ScenarioRef] = field(default_factory=list)
    skipped: list[tuple[ScenarioRef, str]] = field(default_factory=list)
    frames: int = 0
    label_rows: int = 0

    @property
    def total(self) -> int:
        return len(self.loaded) + len(self.skipped)

    def summary(self) -> str:
        by_type = Counter(r.scenario_type for r in self.loaded)
        lines = [
            f"DeepAccident scan of {self.root}",
            f"  scenarios found   {self.total}",
            f"  loaded            {len(self.loaded)}  ({self.frames} frames)",
            f"  skipped (broken)  {len(self.skipped)}",
        ]
        lines += [f"    {t:<28} {n}" for t, n in sorted(by_type.items())]
        for ref, reason in self.skipped:
            lines.append(f"  SKIPPED {ref.key}: {reason}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "root": str(self.root),
            "found": self.total,
            "loaded": len(self.loaded),
            "skipped": [{"scenario": r.key, "reason": reason} for r, reason in self.skipped],
        }


def iter_scenarios(
    refs: list[ScenarioRef], cfg: LoaderConfig, report: ScanReport, progress: bool = True, desc: str = "load"
) -> Iterator[Scenario]:
    """Load each scenario in turn; a :class:`DataError` is recorded in ``report`` and skipped."""
    for ref in tqdm(refs, desc=desc, unit="scenario", disable=not progress):
        try:
            scenario = load_scenario(ref, cfg)
        except DataError as err:
            report.skipped.append((ref, str(err)))
            continue
        report.loaded.append(ref)
        report.frames += scenario.num_frames
        report.label_rows += int(scenario.actors.present.sum())
        yield scenario


def scan_dataset(root: Path | str, cfg: LoaderConfig | None = None, progress: bool = True) -> ScanReport:
    """Load every scenario under ``root`` (tracks only, no image opened) and report."""
    cfg = cfg or LoaderConfig()
    report = ScanReport(Path(root))
    for _ in iter_scenarios(discover_scenarios(root, cfg.agent), cfg, report, progress, desc="scan"):
        pass
    return report


def run(cfg) -> int:
    """Scan a DeepAccident root (real or simulated): load every scenario, list the broken ones.

    Exit status 1 when any scenario failed to load, so scripts can gate on a clean dataset.
    """
    report = scan_dataset(cfg.data_root, LoaderConfig.from_cfg(cfg.loader), progress=cfg.progress)
    print(report.summary())
    return 1 if report.skipped else 0
