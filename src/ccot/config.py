"""Hydra configuration: where ``configs/`` lives and how a subcommand composes its config."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

_ENV_CONFIG_DIR = "CCOT_CONFIG_DIR"


def config_dir() -> Path:
    """The ``configs/`` directory: ``$CCOT_CONFIG_DIR`` or the repository's ``configs/``."""
    env = os.environ.get(_ENV_CONFIG_DIR)
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / "configs")
    for cand in candidates:
        if cand.is_dir():
            return cand
    raise FileNotFoundError(
        f"ccot's configs/ folder not found (looked at {', '.join(map(str, candidates))}); "
        f"set {_ENV_CONFIG_DIR} to the configs/ folder of a ccot checkout"
    )


def compose(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """Compose ``configs/<config_name>.yaml`` with Hydra ``key=value`` overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=list(overrides))


def to_container(cfg: DictConfig | dict[str, Any]) -> dict[str, Any]:
    """Resolved plain-dict copy of a config."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)


def config_hash(cfg: DictConfig | dict[str, Any]) -> str:
    """Stable short hash of a resolved config (sorted-key JSON, sha256, 16 hex digits)."""
    blob = json.dumps(to_container(cfg), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
