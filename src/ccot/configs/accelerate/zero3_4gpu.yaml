# DeepSpeed ZeRO-3 on one node, 4 GPUs, bf16. Batch size, accumulation and clipping come from
# the ccot train config ("auto" in ds_zero3.json). Run from the repository root (relative path).
#   accelerate launch --config_file src/ccot/configs/accelerate/zero3_4gpu.yaml -m ccot.cli train experiment=ccot_full \
#     dataset=outputs/dataset out_dir=outputs/train/ccot_full
# For 8 GPUs: --num_processes 8 on the command line.
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  deepspeed_config_file: src/ccot/configs/accelerate/ds_zero3.json
  zero3_init_flag: true
downcast_bf16: 'no'
machine_rank: 0
main_training_function: main
mixed_precision: bf16
num_machines: 1
num_processes: 4
rdzv_backend: static
same_network: true
use_cpu: false
