# CPU run of the tiny model (use with lora=tiny): a higher lr (a 64-wide model needs it), no
# checkpointing of activations, no workers, the val loss every 24 steps. Everything else as
# train/default.yaml.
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
eval_every_steps: 24
