"""The counterfactual meta-action tree (the paper's Fig. 2): 3 short-term x 3 long-term leaves.

A leaf applies its short-term acceleration over [t, t + short_term_s] and its long-term one over
[t + short_term_s, t + T_p]; speed is clamped to [0, v_max]; the ego keeps to its own recorded
path (extended along its last heading). Selection picks the least intervention among Safe leaves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ccot.labels.schema import LEAF_ORDER


@dataclass(frozen=True)
class TreeConfig:
    short_term_s: float = 1.0  # [s] T_s
    accel_mps2: dict[str, float] = field(default_factory=lambda: {"acc": 2.0, "main": 0.0, "dec": -2.0})  # [m/s^2]
    v_max_mps: float = 30.0  # [m/s] speed clamp of the rollouts
    first_ttc_step: int = 1  # leaf min TTC over rollout steps first_ttc_step ... K (step 0 is t, shared by all leaves)

    @classmethod
    def from_cfg(cls, cfg) -> TreeConfig:
        kw = {k: cfg[k] for k in cls.__dataclass_fields__ if k in cfg}
        if "accel_mps2" in kw:
            kw["accel_mps2"] = {k: float(v) for k, v in dict(kw["accel_mps2"]).items()}
        return cls(**kw)

    def leaf_accels(self) -> npt.NDArray[np.float64]:
        """(9, 2) short- and long-term accelerations in LEAF_ORDER."""
        return np.array([[self.accel_mps2[s], self.accel_mps2[lo]] for s, lo in LEAF_ORDER])


def leaf_speeds_and_distances(
    v0: float, times: npt.NDArray[np.float64], cfg: TreeConfig
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Speed (9, K) and distance travelled (9, K) of each leaf at ``times`` (seconds from t).

    Each phase has a constant acceleration, so clamping the linear speed of each phase to
    [0, v_max] equals step-by-step clamping; distance is the exact integral of that speed.
    """
    acc = cfg.leaf_accels()
    ts = cfg.short_term_s
    lo, hi = 0.0, cfg.v_max_mps
    t = times[None, :]
    v_short = np.clip(v0 + acc[:, :1] * np.minimum(t, ts), lo, hi)
    v1 = np.clip(v0 + acc[:, 0] * ts, lo, hi)[:, None]
    v_long = np.clip(v1 + acc[:, 1:] * np.maximum(t - ts, 0.0), lo, hi)
    speed = np.where(t <= ts, v_short, v_long)
    # Distance: trapezoids on a fine grid are exact for piecewise-linear speed only between kinks,
    # so integrate each phase in closed form with its clamp.
    dist = _clamped_distance(v0, acc[:, :1], np.minimum(t, ts), lo, hi) + _clamped_distance(
        v1, acc[:, 1:], np.maximum(t - ts, 0.0), lo, hi
    )
    return speed, dist


def _clamped_distance(v0, a, t, lo: float, hi: float):
    """Integral over [0, t] of clip(v0 + a*tau, lo, hi), elementwise (v0 within [lo, hi])."""
    v0 = np.broadcast_to(np.asarray(v0, dtype=np.float64), np.broadcast_shapes(np.shape(v0), np.shape(a), np.shape(t)))
    a = np.broadcast_to(a, v0.shape)
    t = np.broadcast_to(t, v0.shape)
    bound = np.where(a > 0, hi, np.where(a < 0, lo, v0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = np.where(a != 0, (bound - v0) / a, np.inf)
    t_lin = np.minimum(t, np.maximum(t_hit, 0.0))
    return v0 * t_lin + 0.5 * a * t_lin**2 + bound * (t - t_lin)


def follow_path(
    path_xy: npt.NDArray[np.float64], path_yaw: npt.NDArray[np.float64], distance: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Positions and yaws at arc lengths ``distance`` along a recorded path, extended straight.

    Args:
        path_xy: (P, 2) recorded positions from t onward; path_yaw: (P,) their yaws.
        distance: (...) arc lengths from the first point [m].

    Returns:
        (xy (..., 2), yaw (...)). Beyond the recorded path the ego continues along the last yaw.
    """
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # Drop near-duplicate points (a stopped vehicle) so the arc-length axis strictly increases.
    keep = np.concatenate([[True], np.diff(np.floor(s / 0.01)) > 0])
    s, xy, yaw = s[keep], path_xy[keep], np.unwrap(path_yaw[keep])
    d = np.asarray(distance, dtype=np.float64)
    out_x = np.interp(d, s, xy[:, 0])
    out_y = np.interp(d, s, xy[:, 1])
    out_yaw = np.interp(d, s, yaw)
    beyond = np.maximum(d - s[-1], 0.0)
    out_x = out_x + beyond * np.cos(yaw[-1])
    out_y = out_y + beyond * np.sin(yaw[-1])
    return np.stack([out_x, out_y], axis=-1), out_yaw


def select_leaf(
    min_ttc: npt.NDArray[np.float64],
    safe: npt.NDArray[np.bool_],
    mean_l2: npt.NDArray[np.float64],
    cfg: TreeConfig,
) -> int:
    """Index (in LEAF_ORDER) of the selected leaf.

    Among Safe leaves: the smallest mean L2 to the expert's recorded future (least intervention),
    ties to the larger min TTC, then to less acceleration. With no Safe leaf: the largest min
    TTC, ties to more braking. Ties compare values rounded to 1e-6.
    """
    acc = cfg.leaf_accels()
    total_acc = acc.sum(axis=1)
    short_acc = acc[:, 0]
    ttc = np.where(np.isfinite(min_ttc), np.round(min_ttc, 6), np.inf)
    idx = np.arange(len(LEAF_ORDER))
    if safe.any():
        cand = idx[safe]
        # lexsort: last key is primary.
        order = np.lexsort((short_acc[cand], total_acc[cand], -ttc[cand], np.round(mean_l2[cand], 6)))
        return int(cand[order[0]])
    order = np.lexsort((short_acc, total_acc, -ttc))
    return int(order[0])
