"""Planar geometry shared by every stage: frames, oriented boxes, their overlap at an instant and throughout a step.

All functions are pure and vectorised with numpy broadcasting. Units: metres, radians.
The one CARLA left-handed to right-handed conversion of the project lives here
(:func:`carla_to_right_handed`); nothing else in ccot flips an axis.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Boxes overlapping by less than this are treated as touching, which counts as overlap, so
# that round-off in a rotation never turns a contact into a miss (metres).
OVERLAP_TOLERANCE_M = 1e-9


def carla_to_right_handed(xyz: FloatArray, yaw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Convert positions and yaws from CARLA's left-handed frame to ccot's right-handed one.

    CARLA (and DeepAccident's LiDAR and world frames) use x forward/east, y right/south,
    z up, with yaw turning from +x towards +y. ccot uses x forward/east, y left/north, z up,
    with yaw counter-clockwise. The conversion is y -> -y and yaw -> -yaw; it is its own
    inverse, so the simulator uses this same function to write files.

    Args:
        xyz: (..., 3) or (..., 2) positions in metres.
        yaw: (...) yaw angles in radians.

    Returns:
        (xyz, yaw) in the other handedness; new arrays, inputs untouched.
    """
    out = np.array(xyz, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out, -np.asarray(yaw, dtype=np.float64)


def velocity_carla_to_right_handed(vxy: FloatArray) -> FloatArray:
    """Convert (..., 2) velocity components from CARLA's axes to right-handed axes (vy -> -vy)."""
    out = np.array(vxy, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_of_rotation(matrix: FloatArray) -> FloatArray:
    """Yaw (radians) of the rotation part of (..., 4, 4) or (..., 3, 3) matrices: atan2(R10, R00)."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.arctan2(m[..., 1, 0], m[..., 0, 0])


def to_local_frame(
    xy: FloatArray, yaw: FloatArray, origin_xy: FloatArray, origin_yaw: float
) -> tuple[FloatArray, FloatArray]:
    """Express world positions and yaws in a frame at ``origin`` (x forward, y left).

    Args:
        xy: (..., 2) world positions, metres.
        yaw: (...) world yaws, radians.
        origin_xy: (2,) origin of the local frame in the world, metres.
        origin_yaw: heading of the local frame's x axis in the world, radians.

    Returns:
        (local_xy, local_yaw) with local_yaw wrapped to [-pi, pi).
    """
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    d = np.asarray(xy, dtype=np.float64) - np.asarray(origin_xy, dtype=np.float64)
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    return local, wrap_angle(np.asarray(yaw, dtype=np.float64) - origin_yaw)


def box_corners(x: FloatArray, y: FloatArray, yaw: FloatArray, length: FloatArray, width: FloatArray) -> FloatArray:
    """Corners of oriented rectangles, counter-clockwise from front-left: shape (..., 4, 2)."""
    x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    # Local corner offsets (front-left, back-left, back-right, front-right).
    lx = np.stack([hl, -hl, -hl, hl], axis=-1)
    ly = np.stack([hw, hw, -hw, -hw], axis=-1)
    cx = x[..., None] + c[..., None] * lx - s[..., None] * ly
    cy = y[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([cx, cy], axis=-1)


def boxes_overlap(box_a: FloatArray, box_b: FloatArray) -> npt.NDArray[np.bool_]:
    """Whether oriented rectangles overlap (touching counts), by the separating axis theorem.

    The candidate axes are the two edge directions of each box. On an axis u the boxes are
    separated when ``|u . d| > r_a + r_b``, with d the centre offset and r the box's projected
    half-extent (``half_length * |u . heading| + half_width * |u . normal|``).

    Args:
        box_a: (..., 5) rows of (x, y, yaw, length, width) in metres / radians.
        box_b: (..., 5) same layout; broadcast against ``box_a``.

    Returns:
        Boolean array of the broadcast shape. NaN in either box gives False (an absent actor).
    """
    a = np.asarray(box_a, dtype=np.float64)
    b = np.asarray(box_b, dtype=np.float64)
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    ca, sa = np.cos(a[..., 2]), np.sin(a[..., 2])
    cb, sb = np.cos(b[..., 2]), np.sin(b[..., 2])
    hla, hwa, hlb, hwb = a[..., 3] / 2, a[..., 4] / 2, b[..., 3] / 2, b[..., 4] / 2
    c = np.abs(ca * cb + sa * sb)  # |cos(yaw_b - yaw_a)|
    s = np.abs(ca * sb - sa * cb)  # |sin(yaw_b - yaw_a)|
    tol = OVERLAP_TOLERANCE_M
    with np.errstate(invalid="ignore"):
        sep = (
            (np.abs(ca * dx + sa * dy) > hla + hlb * c + hwb * s + tol)  # box a's heading axis
            | (np.abs(-sa * dx + ca * dy) > hwa + hlb * s + hwb * c + tol)  # box a's normal axis
            | (np.abs(cb * dx + sb * dy) > hlb + hla * c + hwa * s + tol)  # box b's heading axis
            | (np.abs(-sb * dx + cb * dy) > hwb + hla * s + hwa * c + tol)  # box b's normal axis
        )
        valid = ~(np.isnan(a).any(-1) | np.isnan(b).any(-1))
    return valid & ~sep


# ----------------------------------------------------------------------------------------------
# Continuous contact: boxes moving between their poses at successive steps

# A turning box is bounded by its box at the mid heading grown by what the turn moves its points;
# bisection stops once that bound is below this [m]: a contact is then declared, the boxes lying
# within (1 + sqrt 2) x this of touching (the records' 4-decimal poses resolve 50 um).
ROTATION_TOLERANCE_M = 1e-6
MAX_BISECTIONS = 48  # a step is split at most this often (2^-48 of a step; never reached in practice)
# Once a contact within a step is proven, its first touch is sought to this fraction of the step (0.1 ms)
FIRST_TOUCH_RESOLUTION = 2.0**-10


def _minkowski_entry(d0x: FloatArray, d0y: FloatArray, ex: FloatArray, ey: FloatArray, yaw_a: FloatArray,
                     hla: FloatArray, hwa: FloatArray, yaw_b: FloatArray, hlb: FloatArray, hwb: FloatArray,
                     grow: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Where the segment ``d0 + s e`` (s in [0, 1]) lies in the Minkowski sum of two boxes (yaws,
    half lengths, half widths), each of its four slabs widened by ``grow`` [m].

    The sum of two rectangles is a centrally symmetric convex polygon whose edges are the boxes'
    edges, so it is exactly the intersection of the four slabs ``|u . x| <= R(u)`` on the boxes'
    heading and normal axes u, with ``R(u)`` the summed projected half-extents
    (:func:`boxes_overlap`'s radii). On each slab the segment's parameter range is an interval; the
    segment meets the polygon exactly where the four intervals (and [0, 1]) overlap.

    Returns:
        (s_in, s_out): the segment lies in it for s_in <= s <= s_out; s_in > s_out where never.
    """
    ca, sa, cb, sb = np.cos(yaw_a), np.sin(yaw_a), np.cos(yaw_b), np.sin(yaw_b)
    c = np.abs(ca * cb + sa * sb)  # |cos(yaw_b - yaw_a)|
    s = np.abs(ca * sb - sa * cb)  # |sin(yaw_b - yaw_a)|
    extra = grow + OVERLAP_TOLERANCE_M
    s_in, s_out = np.zeros(d0x.shape), np.ones(d0x.shape)
    for ux, uy, radius in ((ca, sa, hla + hlb * c + hwb * s), (-sa, ca, hwa + hlb * s + hwb * c),
                           (cb, sb, hlb + hla * c + hwa * s), (-sb, cb, hwb + hla * s + hwa * c)):
        p0 = ux * d0x + uy * d0y  # where the segment starts on this axis
        dp = ux * ex + uy * ey  # and how far it moves along it
        r = radius + extra
        moving = dp != 0.0
        inside = np.abs(p0) <= r
        step = np.where(moving, dp, 1.0)
        t1, t2 = (-r - p0) / step, (r - p0) / step
        s_in = np.maximum(s_in, np.where(moving, np.minimum(t1, t2), np.where(inside, -np.inf, np.inf)))
        s_out = np.minimum(s_out, np.where(moving, np.maximum(t1, t2), np.where(inside, np.inf, -np.inf)))
    return s_in, s_out


def translation_first_touch(rel_start: FloatArray, rel_move: FloatArray, box_a: FloatArray,
                            box_b: FloatArray) -> FloatArray:
    """(...) fraction s in [0, 1] at which two boxes held at their headings first touch (touching
    counts) while the position of b relative to a moves linearly from ``rel_start`` to
    ``rel_start + rel_move`` ((..., 2) [m]); 0 where they overlap at the start, NaN where they never
    touch. Exact: the segment against their Minkowski sum (:func:`swept_contacts` without a turn).

    Args:
        box_a, box_b: (..., 5) rows of (x, y, yaw, length, width); only yaw, length and width are read.
    """
    d0, e = np.asarray(rel_start, dtype=np.float64), np.asarray(rel_move, dtype=np.float64)
    a, b = np.asarray(box_a, dtype=np.float64), np.asarray(box_b, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        s_in, s_out = _minkowski_entry(d0[..., 0], d0[..., 1], e[..., 0], e[..., 1], a[..., 2], a[..., 3] / 2,
                                       a[..., 4] / 2, b[..., 2], b[..., 3] / 2, b[..., 4] / 2, np.zeros(d0.shape[:-1]))
        return np.where(s_in <= s_out, s_in, np.nan)


def _sweep_bound(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray, lo: FloatArray,
                 hi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The slabs of the part [lo, hi] of each step ((n,) fractions) from poses ``a0``, ``b0`` to
    ``a1``, ``b1`` ((n, 5) each): the boxes at their mid headings, widened by what the turn within
    the part can move their points (``2 r sin(alpha / 2)``, ``alpha`` half the part's turn, ``r``
    half the diagonal). Where the relative displacement misses them there is no contact in the part.

    Returns:
        (s_in, s_out, grow): the part's fractions (of its own length) inside the widened sum, s_in >
        s_out where none, and the widening [m] (0 without a turn: the test is then exact).
    """
    turn_a, turn_b = wrap_angle(a1[:, 2] - a0[:, 2]), wrap_angle(b1[:, 2] - b0[:, 2])
    width = hi - lo
    mid = lo + width / 2
    grow = (np.hypot(a1[:, 3], a1[:, 4]) * np.sin(np.abs(turn_a) * width / 4)
            + np.hypot(b1[:, 3], b1[:, 4]) * np.sin(np.abs(turn_b) * width / 4))  # 2 (r_a sin + r_b sin)
    rel0 = (b0[:, :2] - a0[:, :2]) + lo[:, None] * ((b1[:, :2] - b0[:, :2]) - (a1[:, :2] - a0[:, :2]))
    move = width[:, None] * ((b1[:, :2] - b0[:, :2]) - (a1[:, :2] - a0[:, :2]))
    s_in, s_out = _minkowski_entry(rel0[:, 0], rel0[:, 1], move[:, 0], move[:, 1], a0[:, 2] + mid * turn_a,
                                   a1[:, 3] / 2, a1[:, 4] / 2, b0[:, 2] + mid * turn_b, b1[:, 3] / 2, b1[:, 4] / 2, grow)
    return s_in, s_out, grow


def interpolate_poses(p0: FloatArray, p1: FloatArray, f: FloatArray) -> FloatArray:
    """(n, 3) poses a fraction ``f`` (n, 1) of the way from ``p0`` to ``p1`` ((n, >=3): x, y [m], yaw [rad]):
    the centre linearly, the heading along the shorter arc."""
    return np.column_stack([p0[:, :2] + f * (p1[:, :2] - p0[:, :2]), p0[:, 2] + f[:, 0] * wrap_angle(p1[:, 2] - p0[:, 2])])


def _first_touch(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> FloatArray:
    """(n,) fraction of the step at which two boxes first touch while moving from poses ``a0``,
    ``b0`` to ``a1``, ``b1`` ((n, 5) each, none absent, apart at the start), NaN where they never do.

    Centres move linearly and headings turn linearly (the shorter arc), sizes those of ``a1``,
    ``b1``. Without a turn the relative displacement is a segment and the boxes' Minkowski sum a
    fixed polygon: :func:`_minkowski_entry` decides exactly, in one pass. A turning box at any
    heading within ``alpha`` of the interval's mid heading lies inside its mid-heading box grown by
    ``2 r sin(alpha / 2)`` (every point, at most ``r`` = half the diagonal from the centre, moves
    along an arc of that chord), so the sum of the two mid-heading boxes with the slabs widened by
    both growths contains the true sum throughout the interval (:func:`_sweep_bound`): where the
    segment misses it there is no contact (conservative). Otherwise the interval is halved (the
    growth halves with it), a contact is proven by an exact overlap at an interval's start, and
    declared once the growth is below :data:`ROTATION_TOLERANCE_M`. Intervals later than a contact
    already found are dropped; once one is found, the earlier ones still open are refined to
    :data:`FIRST_TOUCH_RESOLUTION` only (the first touch is then known to 0.1 ms, a lower bound).
    """
    n = a0.shape[0]
    best = np.full(n, np.inf)
    item = np.arange(n)
    lo, hi = np.zeros(n), np.ones(n)
    fresh = np.ones(n, dtype=bool)  # lo not tested yet (a left half starts where its parent did, tested apart)
    for level in range(MAX_BISECTIONS + 1):
        keep = lo < best[item]
        item, lo, hi, fresh = item[keep], lo[keep], hi[keep], fresh[keep]
        if not item.size:
            break
        p0, p1, q0, q1 = a0[item], a1[item], b0[item], b1[item]
        s_in, s_out, grow = _sweep_bound(p0, p1, q0, q1, lo, hi)
        width = hi - lo
        maybe = s_in <= s_out
        proven = np.isfinite(best[item]) & (width <= FIRST_TOUCH_RESOLUTION)  # the contact is known, its time close enough
        settled = maybe & ((grow <= ROTATION_TOLERANCE_M) | proven | (level == MAX_BISECTIONS))
        turning = np.flatnonzero(maybe & ~settled)
        at_lo = np.zeros(item.size, dtype=bool)
        j = turning[fresh[turning]]
        if j.size:  # an exact overlap at the interval's start proves a contact there
            f = lo[j, None]
            pose_a = np.column_stack([interpolate_poses(p0[j], p1[j], f), p1[j, 3:5]])
            pose_b = np.column_stack([interpolate_poses(q0[j], q1[j], f), q1[j, 3:5]])
            at_lo[j] = boxes_overlap(pose_a, pose_b)
        found = settled | at_lo
        np.minimum.at(best, item[found], np.where(at_lo, lo, lo + s_in * width)[found])
        split = maybe & ~found
        mid = lo + width / 2
        item = np.concatenate([item[split], item[split]])
        lo, hi = np.concatenate([lo[split], mid[split]]), np.concatenate([mid[split], hi[split]])
        fresh = np.repeat([False, True], split.sum())
    return np.where(np.isfinite(best), best, np.nan)


def xy_bounds(poses: FloatArray, skip_nan: bool = False, never: float = np.nan) -> tuple[FloatArray, FloatArray]:
    """(N, 2) lowest and highest x, y of each row of (N, T, >=2) poses over its T steps: a NaN
    propagates, or with ``skip_nan`` is skipped (a row never seen gives -``never`` / +``never``).
    The steps are moved to the last axis first: numpy reduces a contiguous last axis many times faster."""
    xy = np.ascontiguousarray(np.moveaxis(np.asarray(poses, dtype=np.float64)[..., :2], -2, -1))  # (N, 2, T)
    if not skip_nan:
        return xy.min(axis=-1), xy.max(axis=-1)
    lo, hi = np.fmin.reduce(xy, axis=-1), np.fmax.reduce(xy, axis=-1)
    if not np.isnan(never):
        unseen = np.isnan(lo)
        lo[unseen], hi[unseen] = never, -never
    return lo, hi


def swept_contacts(box_a: FloatArray, box_b: FloatArray) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """Continuous contact of oriented boxes moving between their poses at successive steps.

    Within each step a box's centre moves linearly and its heading turns linearly (by the shorter
    arc), its length and width those of the step's end. Two boxes are in contact in a step when
    they overlap (touching counts, :func:`boxes_overlap`) at some instant of it, both ends included:
    exactly without a turn (the segment of their relative displacement against their Minkowski
    sum), and with one up to :data:`ROTATION_TOLERANCE_M` (bisection of the turn, never missing a
    contact: :func:`_first_touch`). A contact at a step's poses is always found (to rounding at
    the 1e-9 m touching tolerance), so a contact of the step-by-step test is one here too, at the
    same or an earlier step.

    Cheap exact pre-tests: a box lies inside the circle of half its diagonal whatever its heading,
    so only steps where the relative displacement's segment comes within both radii of zero are
    tested further, and of those only the ones whose whole-step slabs (:func:`_sweep_bound`) it
    meets; an absent box (NaN at either end of a step) is tested at the other end alone.

    Args:
        box_a, box_b: (..., T, 5) rows of (x, y, yaw, length, width) [m, rad] at T successive steps,
            broadcast against each other; NaN where a box is absent.

    Returns:
        (contact (..., T-1), contact_at (..., T-1)): whether the boxes touch in step i (from pose
        i to pose i + 1), and where in it the contact is classified, as a fraction of the step:
        0 when they overlap at its start, 1 when they overlap at its end (and not at its start),
        else the first touch between them (a contact found by the sweep alone); NaN without one.
    """
    a = np.asarray(box_a, dtype=np.float64)
    b = np.asarray(box_b, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape, b.shape)
    t = shape[-2]
    a = np.broadcast_to(a, shape).reshape(-1, t, 5)
    b = np.broadcast_to(b, shape).reshape(-1, t, 5)
    m = a.shape[0]
    out_shape = (*shape[:-2], max(t - 1, 0))
    contact = np.zeros((m, max(t - 1, 0)), dtype=bool)
    contact_at = np.full(contact.shape, np.nan)
    if t < 2 or not m:
        return contact.reshape(out_shape), contact_at.reshape(out_shape)
    # [m] (M, T-1) both boxes' half-diagonals summed, the larger of each step's two poses (an absent
    # box may carry no size: fmax ignores its NaN)
    la, wa, lb, wb = a[..., 3], a[..., 4], b[..., 3], b[..., 4]
    reach = 0.5 * (np.sqrt(la * la + wa * wa) + np.sqrt(lb * lb + wb * wb))
    reach = np.fmax(reach[:, :-1], reach[:, 1:]) + 1e-6
    r2 = reach * reach
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]  # (M, T) where b is relative to a
    d2 = dx * dx + dy * dy  # NaN where either box is absent
    ex, ey = dx[:, 1:] - dx[:, :-1], dy[:, 1:] - dy[:, :-1]  # the relative displacement over each step
    ee = ex * ex + ey * ey
    back = -(dx[:, :-1] * ex + dy[:, :-1] * ey)  # e . (-d0): > 0 while the centres still approach
    with np.errstate(invalid="ignore"):  # NaN compares False: a step with an absent end is no candidate
        # the segment's closest point to zero: an end, or its interior foot (|d0|^2 - back^2 / ee)
        near = (np.fmin(d2[:, :-1], d2[:, 1:]) <= r2) | (
            (back > 0) & (back < ee) & (d2[:, :-1] * ee - back * back <= r2 * ee))
        near &= ~np.isnan(d2[:, :-1] + d2[:, 1:])
    ci, ki = np.nonzero(near)
    if ci.size:  # the whole step's slabs (exact without a turn, conservative with one): most candidates end here
        s_in, s_out, _ = _sweep_bound(a[ci, ki], a[ci, ki + 1], b[ci, ki], b[ci, ki + 1], np.zeros(ci.size), np.ones(ci.size))
        maybe = s_in <= s_out
        ci, ki = ci[maybe], ki[maybe]
    absent = np.isnan(d2)
    one_end = absent[:, :-1] != absent[:, 1:]
    if one_end.any():  # an actor appearing (or leaving) within a step: its present end alone, within reach
        si, sk = np.nonzero(one_end)
        sk = np.where(absent[si, sk], sk + 1, sk)
        with np.errstate(invalid="ignore"):
            lone = d2[si, sk] <= r2[si, np.minimum(sk, t - 2)]  # a step with that pose at one end
        si, sk = si[lone], sk[lone]
    else:
        si = sk = np.zeros(0, dtype=np.int64)
    # The poses to test exactly: both ends of each candidate step, the present end of a single one.
    need = np.zeros((m, t), dtype=bool)
    need[ci, ki] = need[ci, ki + 1] = True
    need[si, sk] = True
    at_pose = np.zeros((m, t), dtype=bool)
    at_pose[need] = boxes_overlap(a[need], b[need])
    start, end = at_pose[:, :-1], at_pose[:, 1:]
    contact[:] = start | end
    contact_at[end] = 1.0
    contact_at[start] = 0.0
    between = np.flatnonzero(~(start[ci, ki] | end[ci, ki]))  # apart at both ends: the sweep decides
    if between.size:
        i, k = ci[between], ki[between]
        first = _first_touch(a[i, k], a[i, k + 1], b[i, k], b[i, k + 1])
        hit = ~np.isnan(first)
        contact[i[hit], k[hit]] = True
        contact_at[i[hit], k[hit]] = first[hit]
    return contact.reshape(out_shape), contact_at.reshape(out_shape)


def first_contact(hit: npt.NDArray[np.bool_], at: FloatArray, actor_xy: FloatArray, ego_xy: FloatArray) -> int:
    """Which of the actors in contact within one step (``hit`` (N,) and ``at`` (N,), a column of
    :func:`swept_contacts`) counts: the earliest touch, of several at once the nearest to the ego at the
    step's end (``actor_xy`` (N, 2), ``ego_xy`` (2,) [m])."""
    ns = np.flatnonzero(hit)
    ns = ns[at[ns] == at[ns].min()]
    d = np.hypot(*(actor_xy[ns] - ego_xy).T)
    return int(ns[np.argmin(d)])


# ----------------------------------------------------------------------------------------------
# Paths: arc-length parametrised polylines, extended straight beyond both ends


def path_arc_lengths(path_xy: FloatArray, min_step_m: float = 0.01) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Cumulative arc length of a polyline and which points to keep.

    Points closer than ``min_step_m`` to the previous kept one (a stopped vehicle's repeated
    positions) are dropped, so the kept arc lengths strictly increase.

    Returns:
        (s (P,) cumulative length of every point, keep (P,) bool mask of the kept points).
    """
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], np.diff(np.floor(s / min_step_m)) > 0])
    return s, keep


def follow_path(
    path_xy: FloatArray, path_yaw: FloatArray, distance: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions and yaws at arc lengths ``distance`` along a recorded path, extended straight.

    Args:
        path_xy: (P, 2) positions [m]; path_yaw: (P,) their yaws [rad].
        distance: (...) arc lengths from the first point [m]; beyond the last point the path
            continues along the last yaw (negative distances are clamped to the first point).

    Returns:
        (xy (..., 2), yaw (...)).
    """
    s, keep = path_arc_lengths(path_xy)
    s, xy, yaw = s[keep], path_xy[keep], np.unwrap(path_yaw[keep])
    d = np.asarray(distance, dtype=np.float64)
    out_x = np.interp(d, s, xy[:, 0])
    out_y = np.interp(d, s, xy[:, 1])
    out_yaw = np.interp(d, s, yaw)
    beyond = np.maximum(d - s[-1], 0.0)
    out_x = out_x + beyond * np.cos(yaw[-1])
    out_y = out_y + beyond * np.sin(yaw[-1])
    return np.stack([out_x, out_y], axis=-1), out_yaw


def project_onto_path(points_xy: FloatArray, path_xy: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nearest point of a polyline, extended straight beyond its last point, for each point.

    Args:
        points_xy: (..., 2) positions [m].
        path_xy: (P, 2) polyline, P >= 2 after dropping repeated points (else the single point
            with heading +x is used).

    Returns:
        (s, lateral, tangent_yaw), each (...): arc length of the projection from the first path
        point [m] (beyond the last point the final segment is extended), signed offset to the left
        of the path [m], and the path's heading there [rad].
    """
    s_all, keep = path_arc_lengths(path_xy)
    pts = np.asarray(path_xy, dtype=np.float64)[keep]
    s_k = s_all[keep]
    q = np.asarray(points_xy, dtype=np.float64)
    flat = q.reshape(-1, 2)
    if pts.shape[0] < 2:
        d = flat - pts[0]
        return d[:, 0].reshape(q.shape[:-1]), d[:, 1].reshape(q.shape[:-1]), np.zeros(q.shape[:-1])
    a, b = pts[:-1], pts[1:]  # (S, 2) segments
    ab = b - a
    length = np.linalg.norm(ab, axis=1)
    u = ab / length[:, None]
    rel = flat[:, None, :] - a[None]  # (M, S, 2)
    along = np.einsum("msd,sd->ms", rel, u)
    # Clamp to each segment, except the last one, which extends beyond the path's end.
    upper = np.where(np.arange(len(length)) == len(length) - 1, np.inf, length)
    along_c = np.clip(along, 0.0, upper[None, :])
    foot = a[None] + along_c[..., None] * u[None]
    dist = np.linalg.norm(flat[:, None, :] - foot, axis=-1)
    best = np.argmin(dist, axis=1)
    m = np.arange(flat.shape[0])
    ub = u[best]
    rb = rel[m, best]
    s = s_k[best] + along_c[m, best]
    lateral = ub[:, 0] * rb[:, 1] - ub[:, 1] * rb[:, 0]
    yaw = np.arctan2(ub[:, 1], ub[:, 0])
    shape = q.shape[:-1]
    return s.reshape(shape), lateral.reshape(shape), yaw.reshape(shape)


def grow_boxes(boxes: FloatArray, margin_m: float) -> FloatArray:
    """(..., 5) boxes (x, y, yaw, l, w) grown by ``margin_m`` on every side (l and w + 2 margin)."""
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[..., 3:5] += 2.0 * margin_m
    return out


def searchsorted_rows(sorted_rows: FloatArray, queries: FloatArray) -> npt.NDArray[np.int64]:
    """Row-wise ``np.searchsorted(..., side="right") - 1``: for each row p, the index of the last
    entry of ``sorted_rows[p]`` (non-decreasing, finite) that is <= each of ``queries[p]``.

    One call for all rows: the rows are shifted apart by a constant larger than any value, so the
    flattened array stays sorted.

    Args:
        sorted_rows: (P, M) non-decreasing rows.
        queries: (P, ...) values; clamped to each row's range, so the result lies in [0, M - 1].
    """
    p_count, m = sorted_rows.shape
    q = np.asarray(queries, dtype=np.float64)
    flat_q = q.reshape(p_count, -1)
    lo, hi = sorted_rows[:, :1], sorted_rows[:, -1:]
    span = float(np.max(hi - lo)) + 1.0
    offset = (np.arange(p_count, dtype=np.float64) * span)[:, None] - lo
    keys = (sorted_rows + offset).ravel()
    found = np.searchsorted(keys, (np.clip(flat_q, lo, hi) + offset).ravel(), side="right") - 1
    idx = found.reshape(p_count, -1) - np.arange(p_count)[:, None] * m
    return np.clip(idx, 0, m - 1).reshape(q.shape)


def follow_paths(paths_xy: FloatArray, paths_yaw: FloatArray, distance: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Batched :func:`follow_path`: P paths of M points each, queried at (P, ...) arc lengths.

    Repeated points (zero-length segments) are stepped over; beyond a path's last point it
    continues straight along its last yaw; negative distances are clamped to the first point.

    Returns:
        (xy (P, ..., 2), yaw (P, ...)).
    """
    p_count, m = paths_yaw.shape
    d = np.asarray(distance, dtype=np.float64)
    q = d.reshape(p_count, -1)  # (P, Q)
    seg = np.hypot(*np.moveaxis(np.diff(paths_xy, axis=1), -1, 0))  # (P, M-1)
    cum = np.concatenate([np.zeros((p_count, 1)), np.cumsum(seg, axis=1)], axis=1)  # (P, M)
    yaw = np.unwrap(paths_yaw, axis=1)
    idx = np.minimum(searchsorted_rows(cum, q), m - 2)  # (P, Q) segment index
    rows = np.arange(p_count)[:, None]
    c0, length = cum[rows, idx], seg[rows, idx]
    frac = np.clip(np.where(length > 0, (q - c0) / np.where(length > 0, length, 1.0), 0.0), 0.0, 1.0)
    x0, x1 = paths_xy[rows, idx], paths_xy[rows, idx + 1]
    xy = x0 + frac[..., None] * (x1 - x0)
    out_yaw = yaw[rows, idx] + frac * (yaw[rows, idx + 1] - yaw[rows, idx])
    beyond = np.maximum(q - cum[:, -1:], 0.0)
    last_yaw = yaw[:, -1:]
    xy = xy + beyond[..., None] * np.stack([np.cos(last_yaw), np.sin(last_yaw)], axis=-1)
    out_yaw = np.where(beyond > 0, last_yaw, out_yaw)
    return xy.reshape(*d.shape, 2), out_yaw.reshape(d.shape)


# Paths per block of the nearest-vertex search: a (32, 31, 31) float block stays in cache (2x faster
# than one (P, Q, M) pass for the labeller's ~600 plan-follower pairs per batch).
_NEAREST_CHUNK = 32


def project_onto_paths(points_xy: FloatArray, paths_xy: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Batched :func:`project_onto_path`: (P, Q, 2) points onto P polylines of M points each.

    For paths sampled at a steady rate (vehicle tracks at 10 Hz), the nearest segment touches the
    nearest vertex, so only the real segments on either side of the nearest vertex are tried (a
    stopped vehicle's repeated points form no segment and are stepped over). The last real segment
    of a path extends beyond its end. A path with no real segment projects to NaN.

    Returns:
        (s, lateral, tangent_yaw), each (P, Q): arc length of the projection from the path's first
        point [m], signed offset to the left of the path [m], the path's heading there [rad].
    """
    paths = np.asarray(paths_xy, dtype=np.float64)
    pts = np.asarray(points_xy, dtype=np.float64)
    p_count, m = paths.shape[:2]
    s_count = m - 1
    # x and y apart, contiguous: the (P, Q, M) distance pass and the gathers below run on plain rows.
    ax, ay = np.ascontiguousarray(paths[..., 0]), np.ascontiguousarray(paths[..., 1])
    px, py = np.ascontiguousarray(pts[..., 0]), np.ascontiguousarray(pts[..., 1])
    abx, aby = ax[:, 1:] - ax[:, :-1], ay[:, 1:] - ay[:, :-1]  # (P, S)
    length = np.hypot(abx, aby)
    ok = length > 1e-6
    real_len = np.where(ok, length, 0.0)
    unit_div = np.where(ok, length, 1.0)
    ux, uy = abx / unit_div, aby / unit_div
    start = np.cumsum(real_len, axis=1) - real_len  # arc length at each segment start
    seg_idx = np.arange(s_count)
    # For each vertex i: the last real segment ending at or before it, the first starting at or after it.
    prev_real = np.maximum.accumulate(np.where(ok, seg_idx, -1), axis=1)  # (P, S): last real segment <= j
    prev_at = np.concatenate([np.full((p_count, 1), -1), prev_real], axis=1)  # vertex i -> last real segment <= i-1
    next_real = np.minimum.accumulate(np.where(ok, seg_idx, s_count)[:, ::-1], axis=1)[:, ::-1]
    next_at = np.concatenate([next_real, np.full((p_count, 1), s_count)], axis=1)  # vertex i -> first real >= i
    last_real = prev_real[:, -1:]  # (P, 1) the segment that extends beyond the end (-1: none)
    nearest = np.empty(px.shape, dtype=np.int64)  # (P, Q) nearest vertex
    for lo in range(0, p_count, _NEAREST_CHUNK):  # (chunk, Q, M) squared distances, built in place
        hi = lo + _NEAREST_CHUNK
        d2 = px[lo:hi, :, None] - ax[lo:hi, None, :]
        d2 *= d2
        dy = py[lo:hi, :, None] - ay[lo:hi, None, :]
        dy *= dy
        d2 += dy
        nearest[lo:hi] = np.argmin(d2, axis=2)

    rows = np.arange(p_count)[:, None]

    def take(values: FloatArray, idx: npt.NDArray[np.int64]) -> FloatArray:
        return values[rows, idx]  # take_along_axis(values, idx, 1) without its per-call overhead

    best_d = np.full(nearest.shape, np.inf)
    best_s = np.full(nearest.shape, np.nan)
    best_lat = np.full(nearest.shape, np.nan)
    best_j = np.full(nearest.shape, -1)
    for cand in (take(prev_at, nearest), take(next_at, nearest)):
        valid = (cand >= 0) & (cand < s_count)
        j = np.clip(cand, 0, s_count - 1)
        ujx, ujy = take(ux, j), take(uy, j)
        relx, rely = px - take(ax, j), py - take(ay, j)
        along = relx * ujx + rely * ujy
        upper = np.where(j == last_real, np.inf, take(length, j))
        along_c = np.clip(along, 0.0, upper)
        fx, fy = relx - along_c * ujx, rely - along_c * ujy
        d = np.where(valid, fx * fx + fy * fy, np.inf)
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_s = np.where(better, take(start, j) + along_c, best_s)
        best_lat = np.where(better, ujx * rely - ujy * relx, best_lat)
        best_j = np.where(better, j, best_j)
    found = best_j >= 0
    jb = np.maximum(best_j, 0)
    best_yaw = np.where(found, np.arctan2(take(uy, jb), take(ux, jb)), np.nan)
    return best_s, best_lat, best_yaw
