# ccot baselines: model-free planners written as full-variant answers, scored like a model.
#   ccot baselines dataset=outputs/dataset out_dir=outputs/baselines
defaults:
  - eval/metrics@metrics: default
  - _self_

dataset: ???        # ccot build output dir (holds <split>.jsonl), or a records .jsonl file
split: val
limit: null
out_dir: ???        # writes OUT/<baseline>/{generations.jsonl,per_sample.jsonl,summary.json}, OUT/baselines.md
baselines: [expert, constant_velocity, constant_speed, oracle]
cv_heading: straight   # constant_velocity direction: straight (ego +x) | history (last history step)
