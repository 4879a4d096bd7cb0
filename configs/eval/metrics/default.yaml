# Metric definitions of ccot eval / ccot baselines (docs/evaluation.md; metrics-and-anchors section 1).
# Every number in summary.json names its convention in its key (l2_avg@3s, l2_at@1s, coll_any@3s, ...).
variant: full                # answer format of the generations: full | wo_cot | wo_cf | wo_meta (set by the run)
horizons_s: [1.0, 2.0, 3.0]  # T of L2@T and Coll@T (the paper's columns are 1 s and 3 s)
l2_conventions: [avg, at]    # avg = mean over waypoints <= T (ST-P3/VAD/OmniDrive, the paper's); at = error at T (UniAD)
l2_reference: target         # 'l2_*' keys vs the record's target trajectory (target) or the recorded future (expert);
                             # l2_target_* and l2_expert_* are always both written
unparsed_trajectory: stationary  # L2 fallback for an unreadable trajectory: every waypoint at the origin
unparsed_collides: true      # an unreadable trajectory counts as a collision at every step
collision:
  classes: vehicles          # vehicles | all (all adds pedestrians)
  vehicle_classes: [car, van, truck, cyclist, motorcycle]
  include_static: true       # static props (CARLA ids >= 20000) of a counted class are obstacles too
  min_heading_step_m: 0.5    # a waypoint step shorter than this keeps the previous heading
  default_ego_size_m: [3.99, 1.85]  # l, w when a record has no labels.ego_size_m
distance:                    # critical-object distance correct within max(abs_tol_m, rel_tol x truth)
  abs_tol_m: 2.0
  rel_tol: 0.15
# The labeller's vocabulary (docs/labels.md): weather clear | cloudy | wet | wet and cloudy | light rain | rain |
# heavy rain; time of day noon | sunset | night; behaviour going straight | turning left | turning right |
# stopping | stationary.
# Synonyms of the free-text fields, applied to prediction and truth after normalisation
# (lower case; '_', '-' and whitespace runs -> one space). Closed vocabularies (positions,
# Safe/Unsafe, acc/main/dec) have their synonyms in ccot.eval.parse.
synonyms:
  weather:
    sunny: clear
    clear sky: clear
    overcast: cloudy
    rainy: rain
    raining: rain
    wet road: wet
    wet cloudy: wet and cloudy
    cloudy and wet: wet and cloudy
    drizzle: light rain
    soft rain: light rain
    moderate rain: rain
    storm: heavy rain
    hard rain: heavy rain
  time_of_day:
    day: noon
    daytime: noon
    midday: noon
    dusk: sunset
    evening: sunset
    nighttime: night
  road_layout:
    4 way junction: four way junction
    four way intersection: four way junction
    4 way intersection: four way junction
    crossroads: four way junction
    3 way junction: three way junction
    three way intersection: three way junction
    3 way intersection: three way junction
    t junction: three way junction
    t intersection: three way junction
  category:
    vehicle: car
    sedan: car
    bike: cyclist
    bicycle: cyclist
    motorbike: motorcycle
    person: pedestrian
  behavior:
    moving straight: going straight
    driving straight: going straight
    straight: going straight
    stopped: stationary
    parked: stationary
    static: stationary
    braking: stopping
    slowing down: stopping
    left turn: turning left
    right turn: turning right
