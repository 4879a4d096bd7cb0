# ccot scan data_root=DIR : load every scenario of a DeepAccident root and report broken ones.
defaults:
  - loader: default
  - _self_
data_root: ???   # a DeepAccident root (flat or train/val/test layout), real or simulated
progress: true
