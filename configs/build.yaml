# ccot build data_root=DIR out_dir=OUT [labeller.tree.v_max_mps=20 split.mode=official ...]
# Turns DeepAccident scenarios (real or `ccot simulate` output) into DeepAccident-CCoT records.
defaults:
  - loader: default
  - source: deepaccident
  - labeller: rollout
  - _self_
data_root: ???              # DeepAccident root (flat or train/val/test layout)
out_dir: ???                # where train.jsonl, val.jsonl, manifest.json go
agents: [ego_vehicle]       # viewing agents; each gives its own windows (views of a scenario share a split)
split:
  mode: random              # random (scene-level 80/20, stratified by accident/normal) | official (split files)
  val_fraction: 0.2
  seed: 0
overwrite: false            # true: replace what an earlier ccot build wrote in out_dir (nothing else)
batch_windows: 64           # windows labelled together in one vectorised pass (memory ~ 1 MB per window)
progress: true
