# @package metrics
# ST-P3's planning metric (OpenDriveLab/ST-P3: stp3/metrics.py PlanningMetric, evaluate.py), which
# UniAD's collision shares (OpenDriveLab/UniAD planning_metrics.py), reproduced on ccot's records:
# - ego box 4.084 x 1.85 m (cfg.EGO), its centre 0.5 m ahead of the waypoint, no yaw;
# - vehicles and pedestrians; steps where the ground-truth future collides are masked (counted as
#   none, total unchanged); L2 against the recorded future;
# - plan_*_Ts = mean over the steps <= T of the per-step rates over all samples (every sample counts:
#   no validity filter, unlike VAD).
defaults:
  - default
  - _self_
preset: stp3
description: "ST-P3 (UniAD's collision): 4.084 x 1.85 m box 0.5 m ahead, no yaw, vehicles + pedestrians, GT-colliding steps masked, every sample"
l2_reference: expert
headline: {l2: avg, coll: mean}
require_full_future: false
collision:
  classes: all
  heading: none
  box_offset_m: 0.5
  ego_size_m: [4.084, 1.85]
  gt_mask: expert
