# ccot demo: the end-to-end run on the embedded default (simulator + tiny random Qwen2.5-VL), CPU.
#   ccot demo                         # ~the README's `make demo`
#   ccot demo out_dir=/tmp/demo 'stages.simulate=[num_scenarios=4]'
# Each stage gets the demo's paths plus the override list under `stages` (Hydra key=value strings).
out_dir: outputs/demo
overwrite: true        # the demo replaces its own previous outputs
seed: 0
stages:
  simulate: [num_scenarios=16, progress=false]
  build: [progress=false]
  train: [train=tiny, train.epochs=8]
  eval: [batch_size=8, max_new_tokens=1024]
  baselines: []
  tables: []
  viz: [limit=6]
