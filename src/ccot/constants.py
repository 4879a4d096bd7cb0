"""The facts every stage shares, each defined once here (units in the names).

Config files read these through the ``${ccot:NAME}`` resolver (:mod:`ccot.config`) instead of
repeating the numbers, and code imports them; nothing else in ccot states them. Changing one
here changes it everywhere: the labeller's horizon, the waypoint grid the target, the parser and
the metrics share, the ego box used when a record carries none, the tiny model's pixel budget.
"""

from __future__ import annotations

FRAME_RATE_HZ = 10.0  # DeepAccident's label rate
DT_S = 1.0 / FRAME_RATE_HZ  # [s] between consecutive frames, also the rollout step

HISTORY_S = 1.5  # [s] T_h: what the prompt shows (16 samples at 10 Hz)
HORIZON_S = 3.0  # [s] T_p: planning horizon of the target, the leaves and the metrics
SHORT_TERM_S = 1.0  # [s] T_s: short-term meta-action over [t, t + T_s]
ROLLOUT_STEPS = round(HORIZON_S / DT_S)  # 0.1 s steps after t: t + 0.1 ... t + 3.0

WAYPOINT_DT_S = 0.5  # [s] between planned waypoints
NUM_WAYPOINTS = round(HORIZON_S / WAYPOINT_DT_S)  # 6 waypoints
WAYPOINT_TIMES_S: tuple[float, ...] = tuple(round(WAYPOINT_DT_S * k, 6) for k in range(1, NUM_WAYPOINTS + 1))

LEAF_ACCEL_MPS2 = {"acc": 2.0, "main": 0.0, "dec": -2.0}  # [m/s^2] the paper's 2 m/s^2 increments

DEFAULT_EGO_SIZE_M = (3.99, 1.85, 1.62)  # [m] l, w, h when a scenario has no self row (DeepAccident's default)

# Image budget of the Qwen2.5-VL paper setting: 448x252 px (a 1600x900 image keeps its aspect), 144 image
# tokens per image; 56x56 is the processor's own minimum.
PAPER_MIN_PIXELS = 56 * 56
PAPER_MAX_PIXELS = 448 * 252

# Image budget of the tiny test model: a 160x90 or 320x180 JPEG becomes 56x84 px, 6 image tokens.
TINY_MIN_PIXELS = 56 * 56
TINY_MAX_PIXELS = 2 * 56 * 56

__all__ = [
    "DEFAULT_EGO_SIZE_M",
    "DT_S",
    "FRAME_RATE_HZ",
    "HISTORY_S",
    "HORIZON_S",
    "LEAF_ACCEL_MPS2",
    "NUM_WAYPOINTS",
    "PAPER_MAX_PIXELS",
    "PAPER_MIN_PIXELS",
    "ROLLOUT_STEPS",
    "SHORT_TERM_S",
    "TINY_MAX_PIXELS",
    "TINY_MIN_PIXELS",
    "WAYPOINT_DT_S",
    "WAYPOINT_TIMES_S",
]
