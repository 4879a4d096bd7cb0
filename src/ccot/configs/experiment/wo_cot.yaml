# @package _global_
# ablation w/o CoT: meta-action + trajectory only, in the paper's setting:
# Qwen2.5-VL-7B, LoRA r=8, AdamW, 40 epochs (train/default.yaml).
#   ccot train experiment=wo_cot dataset=DIR out_dir=outputs/train/wo_cot
defaults:
  - override /model: qwen2_5_vl_7b

data:
  variant: wo_cot
train:
  epochs: 40
