# The tiny recipe's LoRA (used with train=tiny): the paper's adapters plus the embeddings and the
# output layer trained in full (peft modules_to_save). A 64-wide model has too little in its rank-8
# adapters to re-map its vocabulary for images it never saw in pre-training; the paper recipes keep
# lora/default.yaml (rank 8, language model only).
defaults:
  - default
  - _self_

modules_to_save: [embed_tokens, lm_head]
dropout: 0.0
