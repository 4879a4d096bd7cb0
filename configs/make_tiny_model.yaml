# ccot make-tiny-model: a tiny random Qwen2.5-VL built offline (src/ccot/model/tiny.py).
#   ccot make-tiny-model out_dir=outputs/tiny_model
#   ccot train model.path=outputs/tiny_model train=tiny data.dataset=DIR out_dir=OUT
out_dir: ???
seed: 0             # tokenizer corpus and weight init
vocab_size: 1024    # BPE target before the special tokens (the few-KB corpus yields ~770 merges+bytes)
min_pixels: 3136    # image processor budget: 160x90 / 320x180 JPEGs -> 6 image tokens
max_pixels: 6272
overwrite: false
