# CPU smoke run of the tiny random model: a higher lr (a random model needs it), no
# checkpointing of activations, few workers. Everything else as train/default.yaml.
defaults:
  - default
  - _self_

lr: 2.0e-3
warmup_ratio: 0.0
epochs: 20
per_device_batch_size: 2
grad_accum: 1
gradient_checkpointing: false
logging_steps: 1
save_steps: 100
dataloader_num_workers: 0
