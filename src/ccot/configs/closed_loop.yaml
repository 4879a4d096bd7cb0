# ccot closed-loop: re-run every simulated scenario from its definition with the ego under a policy.
#   ccot closed-loop data_root=outputs/sim policy=expert out_dir=outputs/closed_loop/expert
#   ccot closed-loop data_root=outputs/sim policy=oracle render.enabled=false out_dir=outputs/closed_loop/oracle
#   ccot closed-loop data_root=outputs/sim policy=model model.adapter=outputs/train/full out_dir=outputs/closed_loop/full
# Same config and data -> identical files (wall times go to closed_loop.log); a rerun resumes.
defaults:
  - labeller: rollout                 # the records' labeller (the oracle's tree; inputs and prompts as in ccot build)
  - eval/family@model.family: qwen    # a model's prompt adaptation, as in ccot eval
  - _self_

data_root: ???            # a `ccot simulate` root (holds sim_manifest.json)
policy: ???               # expert | constant_velocity | constant_speed | expert_tracked | oracle | model | custom
out_dir: ???
custom_policy: null       # policy=custom: module:function taking records, returning answer texts
agents: reactive          # reactive: the ego's followers react by IDM | log_replay: every actor replays its script
label: null               # row label in the closed-loop table (default: the policy)
overwrite: false          # true: replace what an earlier ccot closed-loop wrote in out_dir (a same-config rerun resumes)
progress: true
batch_scenarios: 8        # scenarios stepped in lockstep (a model's queries batched over them)
max_plan_extent_m: 200.0  # [m] an answer with a waypoint farther than this is refused (counted, plan kept)

scenarios:
  twins: [accident, normal]
  split: null             # train | val | test (sim_manifest.json's split); null = all
  keys: null              # a list of "<scenario_type>/<name>"; null = all
  limit: null             # the first N after the filters

sim: {}                   # simulator settings the manifest does not record, e.g. {frames: {accident_min: 30}}

episode:
  start_s: 1.5            # [s] the policy takes over (the window needs 1.5 s of history)
  replan_period_s: 0.5    # [s] a new plan every 0.5 s (the camera rate)
  accident_extra_s: 2.0   # [s] an accident recording ends at the impact: drive on this long
  normal_extra_s: 0.0
  stop_at_collision: true # the ego's first contact ends its episode (NeuroNCAP)

vehicle:                  # kinematic bicycle model and physical limits
  wheelbase_fraction: 0.6 # wheelbase = this x the ego's length
  max_accel_mps2: 8.0     # [m/s^2] |a| <= 8
  max_decel_mps2: 8.0
  max_jerk_mps3: 25.0     # [m/s^3] actuator rate of the acceleration
  max_curvature_1pm: 0.25 # [1/m] 4 m turning radius
  max_curvature_rate_1pms: 0.5   # [1/(m s)] steering rate
  max_speed_mps: 30.0

controller:               # pure pursuit (rear axle) + feed-forward and PD on the plan's station
  kind: pure_pursuit
  lookahead_min_m: 2.5
  lookahead_time_s: 0.5
  lookahead_max_m: 15.0
  speed_gain_1ps: 1.5
  station_gain_1ps2: 0.8

metrics:
  ttc_horizon_s: ${ccot:HORIZON_S}
  ttc_threshold_s: 0.95   # nuPlan
  stopped_speed_mps: 0.05
  rear_angle_deg: 150.0   # an actor this far off the ego's heading (from its rear axle) is behind it
  smooth_window: 9        # Savitzky-Golay samples (0.9 s) smoothing accelerations
  derivative_window: 15   # Savitzky-Golay samples (1.5 s) of jerks and yaw rates
  comfort:                # nuPlan's bounds
    min_lon_accel_mps2: -4.05
    max_lon_accel_mps2: 2.40
    max_abs_lat_accel_mps2: 4.89
    max_abs_jerk_mps3: 8.37
    max_abs_lon_jerk_mps3: 4.13
    max_abs_yaw_rate_rps: 0.95
    max_abs_yaw_accel_rps2: 1.93

render:                   # the front cameras, rendered on the fly at the current state
  enabled: true           # false: no images (constant_velocity, oracle, ... need none; a model does)
  width: null             # px; null = the simulated root's
  height: null
  jpeg_quality: null

animation:
  enabled: true           # a bird's-eye GIF per scenario under animations/
  px_per_m: 6.0
  margin_m: 12.0
  frame_stride: 1
  max_side_px: 720

model:                    # policy=model, through ccot eval's backends
  model_path: null        # HF id or path (base with adapter, merged, or zero-shot)
  adapter: null           # LoRA adapter dir
  backend: hf             # hf | vllm
  variant: full
  batch_size: 8
  max_new_tokens: 1024
  min_pixels: null        # the training run's image budget (tiny model: 3136 / 6272)
  max_pixels: null
  dtype: auto
  device: auto
  vllm:
    structured: false
    max_model_len: 32768
    gpu_memory_utilization: 0.9
    tensor_parallel_size: 1
