# LoRA on the language model's linear layers only (src/ccot/model/lora.py: apply_lora), the paper's recipe.
# The vision tower is frozen; its blocks also have gate/up/down_proj, which are never wrapped.
r: 8                  # the paper's rank
alpha: 16             # usually 2*r
dropout: 0.05         # used exactly as given: 0.0 means no dropout
target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]  # all LM linears
bias: none
modules_to_save: []   # peft's modules_to_save: whole LM modules trained too (embed_tokens, lm_head); none in the paper
train_merger: false   # true: also train the vision-language merger in full (modules_to_save)
