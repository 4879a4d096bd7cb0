# @package metrics
# VAD's planning metric (hustvl/VAD: projects/mmdet3d_plugin/VAD/planner/metric_stp3.py and
# VAD_head compute_planner_metric_stp3), reproduced on ccot's records:
# - ego box 4.084 x 1.85 m, its centre 0.5 m ahead of the waypoint, no yaw (axis-aligned);
# - vehicles and pedestrians (occupancy = segmentation OR pedestrian);
# - steps where the ground-truth (recorded) future collides are masked: they count as no collision,
#   the denominator stays; L2 against the recorded future;
# - per sample, L2@T and Coll@T are means over the steps <= T (plan_L2_Ts, plan_obj_box_col_Ts);
#   the summary averages over samples with a full future (fut_valid_flag);
# - the peers test a 0.5 m raster; ccot tests the boxes exactly (docs/evaluation.md).
defaults:
  - default
  - _self_
preset: vad
description: "VAD: 4.084 x 1.85 m box 0.5 m ahead, no yaw, vehicles + pedestrians, GT-colliding steps masked, full-future samples only"
l2_reference: expert
headline: {l2: avg, coll: mean}
require_full_future: true
collision:
  classes: all
  heading: none
  box_offset_m: 0.5
  ego_size_m: [4.084, 1.85]
  gt_mask: expert
