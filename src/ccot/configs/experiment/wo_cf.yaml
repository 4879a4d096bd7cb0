# @package _global_
# ablation w/o counterfactual reasoning (stage 4 removed), in the paper's setting:
# Qwen2.5-VL-7B, LoRA r=8, AdamW, 40 epochs (train/default.yaml).
#   ccot train experiment=wo_cf dataset=DIR out_dir=outputs/train/wo_cf
defaults:
  - override /model: qwen2_5_vl_7b

data:
  variant: wo_cf
train:
  epochs: 40
