"""Data layer: DeepAccident's on-disk format, read into typed scenario objects.

Stage contract: a DeepAccident root (real or simulated) -> :class:`ccot.data.types.Scenario`.
"""

from ccot.data.types import ActorTracks, Calibration, EgoTrack, Scenario, ScenarioMeta, ScenarioRef

__all__ = ["ActorTracks", "Calibration", "EgoTrack", "Scenario", "ScenarioMeta", "ScenarioRef"]
