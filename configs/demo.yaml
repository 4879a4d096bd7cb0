# ccot demo: the end-to-end run on the embedded default (simulator + tiny random Qwen2.5-VL), CPU.
#   ccot demo                                    # what `make demo` runs
#   ccot demo out_dir=/tmp/demo num_scenarios=4 train_max_steps=5 max_new_tokens=64   # a quick smoke run
# Any stage's own overrides go in `extra.<stage>` as quoted strings:
#   ccot demo 'extra.build=["labeller.tree.v_max_mps=20"]'
out_dir: outputs/demo
overwrite: true          # the demo replaces its own previous outputs
seed: 0
num_scenarios: 16        # scenario folders to simulate (8 accident/normal twin pairs)
train_epochs: 24         # tiny model LoRA epochs on the train split (about 3-4 minutes on 2 cores)
train_max_steps: null    # overrides train_epochs when set
eval_batch_size: 8
max_new_tokens: 1024     # greedy decoding budget of the tiny model
viz_limit: 6             # samples drawn per visualised run
extra:
  simulate: [progress=false, "agents=[ego_vehicle]"]   # the agents build reads (build.agents); all five: drop it
  build: [progress=false]
  train: [train=tiny]
  eval: []
  baselines: []
  tables: []
  viz: []
