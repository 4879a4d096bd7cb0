"""Every shipped accelerate config passes accelerate's own launch preparation, from outside the checkout.

``ccot launch-config NAME out_dir=DIR`` writes the config; the test then replays what ``accelerate launch
--config_file DIR/NAME.yaml -m ccot.cli train ...`` does before it starts a process (accelerate 1.16,
``accelerate/commands/launch.py``): ``_validate_launch_command`` (reads the YAML), the launcher's
environment (``prepare_deepspeed_cmd_env`` / ``prepare_multi_gpu_env``), torchrun's launch config
(``torch.distributed.run.config_from_args``), and, in that environment, the plugin each rank's
``Accelerator`` builds: ``DeepSpeedPlugin()`` (which reads the JSON) or ``FullyShardedDataParallelPlugin()``.
No GPU and no DeepSpeed install are needed for any of it (``DeepSpeedPlugin`` only parses the JSON);
the engines themselves run in ``test_engines.py`` (2 CPU processes, the ``device=cpu`` configs).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from ccot.cli import main
from ccot.train.launch_config import shipped_launch_configs

accelerate_launch = pytest.importorskip("accelerate.commands.launch")
accelerate_utils_launch = pytest.importorskip("accelerate.utils.launch")

REPO = Path(__file__).resolve().parents[2]
TRAIN_ARGS = ["-m", "ccot.cli", "train", "experiment=ccot_full", "dataset=DIR", "out_dir=RUN"]
EXPECTED = {"ddp_4gpu": ("MULTI_GPU", 4), "ddp_8gpu": ("MULTI_GPU", 8), "fsdp_4gpu": ("FSDP", 4),
            "zero2_4gpu": ("DEEPSPEED", 4), "zero3_4gpu": ("DEEPSPEED", 4)}


@pytest.fixture
def outside(tmp_path, monkeypatch) -> Path:
    """A working directory outside the checkout (relative paths into src/ would not resolve there)."""
    cwd = tmp_path / "job"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    for key in list(os.environ):  # a launcher's variables from the environment would mask the config's
        if key.startswith(("ACCELERATE_", "FSDP_")):
            monkeypatch.delenv(key)
    return cwd


def replay_launch(config_file: Path, monkeypatch=None):
    """What ``accelerate launch --config_file FILE -m ccot.cli train ...`` builds before starting processes:
    ``(args, launcher environment, torchrun LaunchConfig, plugin or None)``."""
    import torch.distributed.run as distrib_run
    from accelerate.utils import DeepSpeedPlugin, FullyShardedDataParallelPlugin, patch_environment

    parser = accelerate_launch.launch_command_parser()
    args = parser.parse_args(["--config_file", str(config_file), *TRAIN_ARGS])
    args, defaults, mp_from_config_flag = accelerate_launch._validate_launch_command(args)
    plugin = None
    if args.use_deepspeed:  # as launch_command() does before deepspeed_launcher()
        fields = list(defaults.deepspeed_config.keys()) if defaults else []
        if mp_from_config_flag:
            fields.append("mixed_precision")
        args.deepspeed_fields_from_accelerate_config = ",".join(fields)
        _, env = accelerate_utils_launch.prepare_deepspeed_cmd_env(args)
        with patch_environment(**{k: v for k, v in env.items() if k.startswith("ACCELERATE_")}):
            plugin = DeepSpeedPlugin()  # TrainingArguments then sets its precision (see deepspeed_precision)
    else:
        env = accelerate_utils_launch.prepare_multi_gpu_env(args)
        if args.use_fsdp:
            if monkeypatch is not None:  # the one device check of the plugin: a rank runs on a GPU, this test on a CPU
                import accelerate.utils.dataclasses as acc_dataclasses
                import torch

                monkeypatch.setattr(acc_dataclasses, "get_torch_accelerator_backend", lambda: ("cuda", torch.cuda))
            with patch_environment(**{k: v for k, v in env.items() if k.startswith(("ACCELERATE_", "FSDP_"))}):
                plugin = FullyShardedDataParallelPlugin()
    torchrun_args = accelerate_launch._filter_args(
        args, distrib_run.get_args_parser(),
        ["--training_script", args.training_script, "--training_script_args", args.training_script_args])
    launch_cfg, cmd, cmd_args = distrib_run.config_from_args(torchrun_args)
    return args, env, (launch_cfg, cmd, cmd_args), plugin


def deepspeed_precision(plugin, env: dict[str, str], bf16: bool) -> bool:
    """The DeepSpeed bf16 a rank runs with: what ``TrainingArguments(bf16=...)`` hands the plugin (transformers 5:
    ``set_mixed_precision("bf16" if bf16 else $ACCELERATE_MIXED_PRECISION)``, which fills the JSON's ``"auto"``)."""
    import copy

    plugin = copy.deepcopy(plugin)
    plugin.set_mixed_precision("bf16" if bf16 else env["ACCELERATE_MIXED_PRECISION"])
    return plugin.deepspeed_config["bf16"]["enabled"]


def test_every_shipped_config_is_covered():
    assert set(shipped_launch_configs()) == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_launch_config_passes_accelerates_launch_preparation(name, outside, capsys, monkeypatch):
    assert main(["launch-config", name, "out_dir=launch"]) == 0
    assert "accelerate launch --config_file" in capsys.readouterr().out
    config_file = outside / "launch" / f"{name}.yaml"
    cfg = yaml.safe_load(config_file.read_text())
    kind, nproc = EXPECTED[name]
    assert cfg["distributed_type"] == kind and cfg["num_processes"] == nproc

    args, env, (launch_cfg, cmd, cmd_args), plugin = replay_launch(config_file, monkeypatch)
    assert launch_cfg.min_nodes == launch_cfg.max_nodes == 1 and int(launch_cfg.nproc_per_node) == nproc
    assert cmd_args[-len(TRAIN_ARGS):] == TRAIN_ARGS  # python [-u] -m ccot.cli train ...
    if kind == "DEEPSPEED":
        ds_path = Path(cfg["deepspeed_config"]["deepspeed_config_file"])
        assert ds_path.is_absolute() and ds_path.is_file() and REPO not in ds_path.parents
        assert "mixed_precision" not in cfg  # accelerate refuses it next to deepspeed_config_file
        assert env["ACCELERATE_DEEPSPEED_CONFIG_FILE"] == str(ds_path)
        stage = int(name[len("zero")])
        assert plugin.zero_stage == stage and plugin.hf_ds_config.is_zero3() == (stage == 3)
        assert plugin.zero3_init_flag == (stage == 3)
        assert json.loads(ds_path.read_text())["bf16"] == {"enabled": "auto"}  # follows train.bf16
        for bf16 in (True, False):  # a bf16 GPU (train.bf16: auto -> true), and a V100 or CPU (-> false): no clash
            assert deepspeed_precision(plugin, env, bf16) is bf16
        assert json.loads(ds_path.read_text())["gradient_accumulation_steps"] == "auto"  # from ccot's train config
    else:
        assert env["ACCELERATE_MIXED_PRECISION"] == "bf16"
    if kind == "FSDP":
        assert plugin.use_orig_params is True  # LoRA: frozen and trainable parameters in one unit
        assert plugin.activation_checkpointing is True and plugin.sync_module_states is True
        assert set(plugin.transformer_cls_names_to_wrap) == {"Qwen2_5_VLDecoderLayer", "Qwen2_5_VLVisionBlock"}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_device_cpu_and_num_processes_write_the_same_engine_for_cpu_processes(name, outside, monkeypatch):
    """``device=cpu num_processes=2``: the form test_engines.py launches (gloo, no bf16, FSDP without the GPU-only
    broadcast of rank 0's weights)."""
    assert main(["launch-config", name, "out_dir=launch", "num_processes=2", "device=cpu"]) == 0
    config_file = outside / "launch" / f"{name}.yaml"
    cfg = yaml.safe_load(config_file.read_text())
    assert cfg["distributed_type"] == EXPECTED[name][0] and cfg["num_processes"] == 2 and cfg["use_cpu"] is True
    assert "gpu_ids" not in cfg and "device=cpu" in config_file.read_text().splitlines()[0]
    args, env, (launch_cfg, _, _), plugin = replay_launch(config_file, monkeypatch)
    assert int(launch_cfg.nproc_per_node) == 2 and args.use_cpu is True
    assert env["ACCELERATE_MIXED_PRECISION"] == "no"
    if cfg["distributed_type"] == "DEEPSPEED":
        assert "mixed_precision" not in cfg and deepspeed_precision(plugin, env, False) is False
    if cfg["distributed_type"] == "FSDP":
        assert plugin.sync_module_states is False and plugin.cpu_ram_efficient_loading is False
        assert plugin.use_orig_params is True


def test_launch_config_refuses_bad_options(outside):
    from ccot.config import ConfigError

    with pytest.raises(ConfigError, match="device"):
        main(["launch-config", "ddp_4gpu", "out_dir=launch", "device=tpu"])
    with pytest.raises(ConfigError, match="num_processes"):
        main(["launch-config", "ddp_4gpu", "out_dir=launch", "num_processes=0"])


def test_the_replay_refuses_mixed_precision_beside_a_deepspeed_json(outside):
    """The check the ZeRO configs used to fail: accelerate's own error, so the replay above can fail."""
    main(["launch-config", "zero2_4gpu", "out_dir=launch"])
    path = outside / "launch" / "zero2_4gpu.yaml"
    cfg = yaml.safe_load(path.read_text())
    cfg["mixed_precision"] = "bf16"
    bad = outside / "launch" / "bad.yaml"
    bad.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match="When using `deepspeed_config_file`, the following accelerate config"):
        replay_launch(bad)


def test_launch_config_refuses_unknown_names_and_foreign_files(outside):
    from ccot.config import ConfigError

    with pytest.raises(ConfigError, match="shipped: ddp_4gpu"):
        main(["launch-config", "zero9", "out_dir=launch"])
    (outside / "launch").mkdir()
    (outside / "launch" / "ddp_4gpu.yaml").write_text("mine\n")
    with pytest.raises(FileExistsError, match="overwrite=true"):
        main(["launch-config", "ddp_4gpu", "out_dir=launch"])
    assert main(["launch-config", "ddp_4gpu", "out_dir=launch", "overwrite=true"]) == 0
    assert main(["launch-config", "name=ddp_4gpu", "out_dir=launch"]) == 0  # same content: rewritten quietly
    # a foreign YAML beside a config that also writes a DeepSpeed JSON: refused before either is written
    (outside / "ds").mkdir()
    (outside / "ds" / "zero2_4gpu.yaml").write_text("mine\n")
    with pytest.raises(FileExistsError, match="zero2_4gpu.yaml exists with other content"):
        main(["launch-config", "zero2_4gpu", "out_dir=ds"])
    assert sorted(p.name for p in (outside / "ds").iterdir()) == ["zero2_4gpu.yaml"]  # no ds_zero2.json, no temp file


def test_launch_config_files_are_readable_by_all(outside):
    """0644 under the usual umask (the user's umask decides, as for any file they write), not mkstemp's 0600."""
    old = os.umask(0o022)
    try:
        assert main(["launch-config", "zero3_4gpu", "out_dir=launch"]) == 0
    finally:
        os.umask(old)
    for name in ("zero3_4gpu.yaml", "ds_zero3.json"):
        assert (outside / "launch" / name).stat().st_mode & 0o777 == 0o644, name


def test_deepspeed_on_cpu_builds_no_shared_memory_op(monkeypatch):
    """A DeepSpeed launch on CPU must not JIT-compile deepspeed_shm_comm (40-70 s at a machine's first start):
    after ccot's preflight, DeepSpeed's own build_shm_op returns None without building."""
    pytest.importorskip("deepspeed")
    import deepspeed.ops
    from deepspeed.comm.torch import build_shm_op

    from ccot.train.arguments import require_launch_extras

    monkeypatch.setenv("ACCELERATE_USE_DEEPSPEED", "true")
    monkeypatch.setenv("ACCELERATE_DEEPSPEED_ZERO_STAGE", "2")
    monkeypatch.setitem(deepspeed.ops.__compatible_ops__, "deepspeed_shm_comm", True)
    require_launch_extras("ccot train")
    assert deepspeed.ops.__compatible_ops__["deepspeed_shm_comm"] is False
    assert build_shm_op() is None
