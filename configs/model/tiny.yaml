# A tiny random Qwen2.5-VL (real architecture, ~0.4 M parameters) for CPU tests and smoke runs.
# Built offline by `ccot make-tiny-model out_dir=DIR`; the trainer builds it here when missing.
name: tiny
path: ${oc.env:CCOT_CACHE_DIR,'~/.cache/ccot'}/tiny-qwen2_5_vl
build_if_missing: true
attn_implementation: sdpa
# Image budget: a 160x90 / 320x180 camera JPEG -> 56x84 px -> 6 image tokens (72 per 12-image sample).
min_pixels: 3136      # 56*56
max_pixels: 6272      # 2*56*56
max_length: 4096      # sequence budget (text + image tokens)
