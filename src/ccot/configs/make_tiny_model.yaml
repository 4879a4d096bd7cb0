# ccot make-tiny-model: the tiny Qwen2.5-VL built offline (src/ccot/train/tiny_base.py).
#   ccot make-tiny-model dataset=outputs/dataset          # pre-trained on its train split, cached by the data's hash
#   ccot make-tiny-model out_dir=outputs/tiny_random      # random weights (tests, benchmarks)
#   ccot train dataset=outputs/dataset out_dir=OUT train=tiny lora=tiny   # builds or reuses the same base
# Build settings (vocab, pre-training steps, image budget) come from configs/model/tiny.yaml (model.tiny.*).
defaults:
  - model: tiny
  - _self_
dataset: null       # a `ccot build` folder: pre-train on its train.jsonl (never val/test)
out_dir: null       # default with dataset: model.cache_dir/<hash>; required without dataset
overwrite: false    # rebuild / replace a non-empty out_dir
progress: true      # pre-training progress bar
