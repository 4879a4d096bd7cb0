"""An animated bird's-eye view (GIF) of one closed-loop episode, with the ego's plan at every replanning step.

North up, a fixed view over everything the ego, its script and its accident partner cover. The
road is the simulator's own ground map (:func:`ccot.sim.render.ground_classes`: asphalt, lane
markings, pavement). Drawn at each frame: every actor's box (the partner orange, the ego's
reacting followers blue, other traffic grey, parked props dark), the ego's box (green; red from a
collision on), its trail, the expert's scripted path as a thin line, the plan in force (magenta
line and dots at its six waypoints) and the earlier plans faintly; the header says the policy,
the time, the speed and, at a replanning step whose answer was unparseable, that the plan was
kept. The GIF plays in real time (10 Hz, or slower with ``frame_stride``); its bytes depend only
on the trace (a fixed palette, no dithering).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ccot.closedloop.config import AnimationConfig
from ccot.closedloop.world import EpisodeTrace
from ccot.constants import DT_S
from ccot.geometry import box_corners
from ccot.sim.render import ASPHALT, GRASS, PAVEMENT, WHITE, YELLOW, ground_classes

# Palette indices
(BG_GRASS, BG_PAVEMENT, BG_ASPHALT, BG_WHITE, BG_YELLOW, EGO, EGO_HIT, PARTNER, FOLLOWER, TRAFFIC, PROP, PLAN, OLD_PLAN,
 TRAIL, SCRIPT, TEXT, TEXT_BG, ALERT) = range(18)
PALETTE = [
    (96, 120, 80), (150, 148, 142), (70, 72, 76), (225, 225, 220), (215, 180, 60),
    (40, 200, 90), (230, 40, 40), (245, 140, 30), (60, 130, 235), (175, 175, 180), (95, 95, 100),
    (235, 60, 220), (170, 110, 165), (20, 120, 60), (200, 200, 120), (255, 255, 255), (20, 20, 25), (255, 210, 0),
]
MIN_HALF_VIEW_M = 35.0  # [m] the view spans at least 70 m
_GROUND_TO_INDEX = {GRASS: BG_GRASS, PAVEMENT: BG_PAVEMENT, ASPHALT: BG_ASPHALT, WHITE: BG_WHITE, YELLOW: BG_YELLOW}


class _View:
    """World (x east, y north) -> pixel mapping of one animation."""

    def __init__(self, trace: EpisodeTrace, cfg: AnimationConfig):
        roles = trace.actor_roles
        pts = [trace.ego_xy, trace.script_ego_xy]
        if "other" in roles:
            pts.append(trace.script_actor_xy[roles.index("other")])
        for p in trace.plans:
            pts.append(p.waypoints_world)
        xy = np.concatenate(pts)
        lo, hi = xy.min(axis=0) - cfg.margin_m, xy.max(axis=0) + cfg.margin_m
        centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, MIN_HALF_VIEW_M)
        self.lo, self.hi = centre - half, centre + half
        self.scale = min(cfg.px_per_m, cfg.max_side_px / float(2 * half.max()))
        self.size = tuple(int(np.ceil(v)) for v in 2 * half * self.scale)

    def px(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) world points -> (..., 2) pixel coordinates (u right, v down)."""
        p = np.asarray(xy, dtype=np.float64)
        return np.round(np.stack([(p[..., 0] - self.lo[0]) * self.scale, (self.hi[1] - p[..., 1]) * self.scale], axis=-1), 2)


def _pts(a: np.ndarray) -> list[tuple[float, float]]:
    return [tuple(p) for p in a.reshape(-1, 2).tolist()]


def _background(trace: EpisodeTrace, view: _View) -> Image.Image:
    w, h = view.size
    u = (np.arange(w) + 0.5) / view.scale + view.lo[0]
    v = view.hi[1] - (np.arange(h) + 0.5) / view.scale
    junction = trace.spec.plan.junction
    lx, ly = junction.to_local(u[None, :], v[:, None])
    classes = ground_classes(lx, ly, junction)
    lut = np.zeros(256, dtype=np.uint8)
    for cls, idx in _GROUND_TO_INDEX.items():
        lut[cls] = idx
    img = Image.frombytes("P", (w, h), lut[classes].tobytes())
    flat = [c for rgb in PALETTE for c in rgb]
    img.putpalette(flat + [0] * (768 - len(flat)))
    return img


def animate(trace: EpisodeTrace, cfg: AnimationConfig, title: str) -> bytes:
    """GIF bytes of an episode (module docstring)."""
    view = _View(trace, cfg)
    base = _background(trace, view)
    font = ImageFont.load_default_imagefont()
    roles, col, last = trace.actor_roles, trace.collision, trace.last_frame
    n_actors = len(trace.actor_ids)
    # Every box at every frame, in pixels, at once: (N, F, 4, 2) and (F, 4, 2).
    actor_px = view.px(box_corners(trace.actor_xy[..., 0], trace.actor_xy[..., 1], trace.actor_yaw,
                                   trace.actor_sizes[:, None, 0], trace.actor_sizes[:, None, 1]))
    ego_px = view.px(box_corners(trace.ego_xy[:, 0], trace.ego_xy[:, 1], trace.ego_yaw, trace.ego_size[0], trace.ego_size[1]))
    trail_px = view.px(trace.ego_xy)
    script_line = _pts(view.px(trace.script_ego_xy))
    plan_lines = [_pts(view.px(np.vstack([trace.ego_xy[p.frame], p.waypoints_world]))) for p in trace.plans]
    base_colour = [PARTNER if roles[n] == "other" else PROP if trace.actor_static[n] else TRAFFIC for n in range(n_actors)]
    react_from = [trace.reactive.get(int(i), None) for i in trace.actor_ids]
    plan_frames = np.array([p.frame for p in trace.plans], dtype=np.int64)
    steps = list(range(0, last + 1, cfg.frame_stride))
    if steps[-1] != last:
        steps.append(last)
    frames, durations = [], []
    for k in steps:
        current = int(np.searchsorted(plan_frames, k, side="right")) - 1  # the plan in force at frame k
        img = base.copy()
        d = ImageDraw.Draw(img)
        d.line(script_line, fill=SCRIPT, width=1)
        for line in plan_lines[: max(current, 0)]:
            d.line(line, fill=OLD_PLAN, width=1)
        if k >= 1:
            d.line(_pts(trail_px[: k + 1]), fill=TRAIL, width=2)
        for n in range(n_actors):
            colour = FOLLOWER if react_from[n] is not None and react_from[n] <= k else base_colour[n]
            d.polygon(_pts(actor_px[n, k]), fill=colour, outline=TEXT_BG)
        hit = col is not None and k >= col.frame
        d.polygon(_pts(ego_px[k]), fill=EGO_HIT if hit else EGO, outline=TEXT)
        alert = ""
        if current >= 0:
            p = trace.plans[current]
            d.line(plan_lines[current], fill=PLAN, width=2)
            for x, y in plan_lines[current][1:]:
                d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=PLAN)
            if p.status == "unparseable" and k - p.frame < 5:
                alert = "answer unparseable: previous plan kept"
        if hit:
            alert = (f"COLLISION with {col.role} {col.actor_id}: {col.kind}, "
                     f"{'at fault' if col.at_fault else 'not at fault'}, {col.impact_speed_mps:.1f} m/s")
        phase = "replay" if k < trace.start_frame else f"policy {(k - trace.start_frame) * DT_S:+.1f} s"
        d.rectangle([0, 0, view.size[0], 24 if alert else 12], fill=TEXT_BG)
        d.text((3, 1), f"{title}  t={k * DT_S:4.1f} s ({phase})  v={trace.ego_speed[k]:4.1f} m/s", fill=TEXT, font=font)
        if alert:
            d.text((3, 12), alert, fill=EGO_HIT if hit else ALERT, font=font)
        d.text((3, view.size[1] - 12), trace.spec.key, fill=TEXT, font=font)
        frames.append(img)
        durations.append(int(round(1000 * DT_S * cfg.frame_stride)))
    durations[-1] = 1500  # hold the last frame
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=durations, loop=0,
                   optimize=False, disposal=1)
    return buf.getvalue()


def write_animation(trace: EpisodeTrace, cfg: AnimationConfig, title: str, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".gif.tmp")
    tmp.write_bytes(animate(trace, cfg, title))
    tmp.replace(path)
    return path




def write_index(out_dir: Path, rows: list[dict], title: str) -> Path:
    """``animations/index.html``: one row per scenario with its figures and its GIF (relative links)."""
    import html

    cols = ("twin", "trajectory_class", "collision", "collision_type", "ncap_score", "progress", "min_ttc_s", "unparseable")
    head = "".join(f"<th>{c}</th>" for c in ("scenario", *cols, "animation"))
    body = []
    for r in rows:
        gif = f"{r['scenario_type']}__{r['name']}.gif"
        cells = "".join(f"<td>{html.escape(str(r.get(c)))}</td>" for c in cols)
        body.append(f"<tr><td>{html.escape(r['scenario'])}</td>{cells}"
                    f"<td><a href=\"{gif}\"><img src=\"{gif}\" width=\"360\"></a></td></tr>")
    text = (f"<!doctype html><html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title></head><body>"
            f"<h1>{html.escape(title)}</h1><table border=\"1\" cellspacing=\"0\" cellpadding=\"3\"><tr>{head}</tr>"
            + "\n".join(body) + "</table></body></html>\n")
    path = Path(out_dir) / "animations" / "index.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


__all__ = ["animate", "write_animation", "write_index"]
