# @package _global_
# C-CoT, all five stages (Table 1 / Table 2 full row), in the paper's setting:
# Qwen2.5-VL-7B, LoRA r=8, AdamW, 40 epochs (train/default.yaml).
#   ccot train experiment=ccot_full dataset=DIR out_dir=outputs/train/ccot_full
defaults:
  - override /model: qwen2_5_vl_7b

data:
  variant: full
train:
  epochs: 40
