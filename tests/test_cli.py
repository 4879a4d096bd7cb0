"""The `ccot` command: help for every subcommand, and every shipped config composes."""

from __future__ import annotations

from pathlib import Path

import pytest

from ccot.cli import SUBCOMMANDS, main
from ccot.config import compose, config_dir


def test_top_level_help_lists_every_subcommand(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for sub in SUBCOMMANDS:
        assert sub.name in out


@pytest.mark.parametrize("sub", SUBCOMMANDS, ids=[s.name for s in SUBCOMMANDS])
def test_subcommand_help_prints_doc_and_config(sub, capsys):
    assert main([sub.name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: ccot {sub.name}") and f"configs/{sub.config}.yaml" in out


def test_every_subcommand_has_a_config_and_every_root_config_a_subcommand():
    roots = {p.stem for p in config_dir().glob("*.yaml")}
    assert roots == {s.config for s in SUBCOMMANDS}
    for name in roots:
        compose(name)


def test_unknown_subcommand_and_bad_override(capsys):
    assert main(["frobnicate"]) == 2
    assert main(["build", "notanoverride"]) == 2
    assert "key=value" in capsys.readouterr().err


def test_configs_dir_is_the_repository_one():
    assert config_dir() == Path(__file__).resolve().parents[1] / "src" / "ccot" / "configs"
