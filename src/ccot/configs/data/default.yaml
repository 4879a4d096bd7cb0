# Training data: a `ccot build` output folder (train.jsonl, val.jsonl; docs/records.md).
dataset: ???                    # required: dataset=DIR (or data.dataset=DIR)
variant: full                   # full | wo_cot | wo_cf | wo_meta (the paper's Table 2 rows)
min_pixels: ${model.min_pixels} # image budget per image (pixels), the model's default
max_pixels: ${model.max_pixels}
max_length: ${model.max_length} # sequence budget (text + image tokens); never truncated
skip_overlong: false            # false: an over-long sample stops the run, naming it; true: skip and count
drop_leaf_unsafe: false         # true: drop samples whose labels.target_source is leaf_unsafe (no safe target exists); counted
verify_images: true             # decode every distinct image once in the preflight (a bad JPEG is named before training)
