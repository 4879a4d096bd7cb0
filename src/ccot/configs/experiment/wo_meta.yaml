# @package _global_
# ablation w/o meta-action: stages 1-4, then the trajectory only, in the paper's setting:
# Qwen2.5-VL-7B, LoRA r=8, AdamW, 40 epochs (train/default.yaml).
#   ccot train experiment=wo_meta dataset=DIR out_dir=outputs/train/wo_meta
defaults:
  - override /model: qwen2_5_vl_7b

data:
  variant: wo_meta
train:
  epochs: 40
