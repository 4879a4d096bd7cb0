"""Data sources behind one interface: what ``ccot scan`` and ``ccot build`` read scenarios through.

A source turns a root folder into :class:`~ccot.data.types.Scenario` objects for one viewing agent:
:meth:`DataSource.discover` lists the scenarios (every one, so that a broken one is reported rather
than silently skipped) and :meth:`DataSource.load` reads one, raising one of ``load_errors`` (which
name the file and what was expected) when it cannot. The source of a run is the ``source`` config
group: ``configs/source/<name>.yaml`` names a class with Hydra's ``_target_`` and its options, so a
new source (a nuScenes-style or Bench2Drive-style log) is one module with such a class plus one
config file, selected with ``ccot build source=<name> ...``; nothing else changes.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from ccot.data.types import Scenario, ScenarioRef


@runtime_checkable
class DataSource(Protocol):
    """Scenarios of one root, seen by one agent."""

    name: str  # e.g. "deepaccident"
    agent: str  # the viewing agent whose pose defines the ego
    moves: bool  # whether that agent drives (a fixed sensor rig yields no driving windows)
    load_errors: tuple[type[BaseException], ...]  # what a broken scenario raises: recorded and skipped

    def for_agent(self, agent: str) -> DataSource:
        """The same source seen by another agent."""

    def discover(self, root: Path | str) -> list[ScenarioRef]:
        """Every scenario under ``root``, sorted; raises when ``root`` holds none."""

    def load(self, ref: ScenarioRef) -> Scenario:
        """One scenario (tracks, meta, calibration, image paths; no image opened)."""


def make_source(cfg: Mapping[str, Any] | Any) -> DataSource:
    """The source a ``source`` config node names (``_target_`` plus its options).

    Raises:
        ccot.config.ConfigError: the node names no class, or the class is no :class:`DataSource`.
    """
    from hydra.utils import instantiate
    from omegaconf import DictConfig, OmegaConf

    from ccot.config import ConfigError

    node = OmegaConf.create(dict(cfg)) if not isinstance(cfg, DictConfig) else cfg
    if "_target_" not in node:
        raise ConfigError(f"source: expected a '_target_' naming a data source class, got keys {sorted(node)}")
    try:
        source = instantiate(node, _convert_="all")
    except Exception as err:  # hydra wraps import and argument errors
        raise ConfigError(f"source._target_={node._target_!r}: cannot build it ({err})") from None
    if not isinstance(source, DataSource):
        raise ConfigError(f"source._target_={node._target_!r} is not a data source (it needs name, agent, moves, "
                          "load_errors, for_agent, discover and load)")
    return source
