# ccot demo: the end-to-end run on the embedded default (simulator + tiny Qwen2.5-VL), CPU, offline.
#   ccot demo                                    # what `make demo` runs
#   ccot demo out_dir=/tmp/demo num_scenarios=4 train_max_steps=4 max_new_tokens=48   # a quick smoke run
# Any stage's own overrides go in `extra.<stage>` as quoted strings:
#   ccot demo 'extra.build=["labeller.tree.v_max_mps=20"]'
out_dir: outputs/demo
overwrite: true          # the demo replaces its own previous outputs
seed: 0
num_scenarios: 16        # scenario folders to simulate (8 accident/normal twin pairs)
train_epochs: 12         # LoRA epochs of the tiny model on the train split
train_max_steps: null    # overrides train_epochs when set
eval_every_steps: 24     # val answer loss every N steps (and before the first): train/loss.png
eval_batch_size: 8
max_new_tokens: 400      # greedy decoding budget (a full-variant answer is ~100 tokens of the tiny tokenizer)
viz_limit: 6             # samples drawn per visualised run
extra:
  simulate: [progress=false, "agents=[ego_vehicle]"]   # the agents build reads (build.agents); all five: drop it
  build: [progress=false]
  make_tiny_model: [progress=false]
  train: [train=tiny, lora=tiny]
  eval: []
  baselines: []
  tables: []
  viz: []
