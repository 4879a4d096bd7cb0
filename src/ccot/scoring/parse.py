"""Generation text -> C-CoT fields, field by field. Never raises.

:func:`parse_generation` extracts the JSON object of a model's answer (code fences, text around it,
the first balanced ``{...}``), validates it against the variant's schema (``schema_valid``), and,
independently of that verdict, reads every scored field on its own: a broken trajectory does not
lose the scene fields, a misspelt leaf does not lose the risk level. Fields that cannot be read
are listed in ``failures`` with the reason; the scorer counts them as wrong, never drops them.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import orjson
from pydantic import ValidationError

from ccot.labels.schema import ACTIONS, LEAF_ORDER, NUM_WAYPOINTS, POSITIONS, VARIANT_MODELS, check_variant

# The fields each variant's answer holds (scene/critical/risk = stages 1-3, leaf = stage 4,
# meta/trajectory = stage 5).
STAGE1 = ("scene.weather", "scene.time_of_day", "scene.road_layout")
STAGE2 = ("critical.category", "critical.position", "critical.distance_m", "critical.behavior")
STAGE3 = ("risk.level",)
LEAF_NAMES = tuple(f"leaf.{s}-{lo}" for s, lo in LEAF_ORDER)
STAGE5_META = ("meta.short", "meta.long")
TRAJECTORY = "trajectory"

VARIANT_FIELDS: dict[str, tuple[str, ...]] = {
    "full": STAGE1 + STAGE2 + STAGE3 + LEAF_NAMES + STAGE5_META + (TRAJECTORY,),
    "wo_cot": STAGE5_META + (TRAJECTORY,),
    "wo_cf": STAGE1 + STAGE2 + STAGE3 + STAGE5_META + (TRAJECTORY,),
    "wo_meta": STAGE1 + STAGE2 + STAGE3 + LEAF_NAMES + (TRAJECTORY,),
}

# A waypoint farther than this from the ego at t is implausible (no vehicle covers a kilometre in
# 3 s): the trajectory is rejected and counted, never scored with astronomical numbers.
MAX_ABS_COORDINATE_M = 1000.0

_FENCE = re.compile(r"```(?:json|JSON)?\s*(.*?)```", re.DOTALL)
_WS = re.compile(r"[\s_\-]+")


@lru_cache(maxsize=65536)
def _norm_str(value: str) -> str | None:
    out = _WS.sub(" ", value.strip().lower()).strip()
    return out or None


def norm_text(value: Any) -> str | None:
    """Lower case, ``_``/``-``/whitespace runs -> one space, stripped; None for non-strings/empty."""
    if not isinstance(value, str):
        return None
    return _norm_str(value) if len(value) <= 200 else _WS.sub(" ", value.strip().lower()).strip() or None


# Synonyms of the closed vocabularies (applied after norm_text). Free-text fields (weather,
# behaviour, ...) get their synonyms from the metrics config (``metrics.synonyms``).
ACTION_SYNONYMS = {
    "acc": "acc", "accelerate": "acc", "acceleration": "acc", "speed up": "acc",
    "main": "main", "maintain": "main", "keep": "main", "keep speed": "main", "maintain speed": "main",
    "dec": "dec", "decelerate": "dec", "deceleration": "dec", "brake": "dec", "slow down": "dec",
}
RISK_SYNONYMS = {"safe": "Safe", "unsafe": "Unsafe", "not safe": "Unsafe", "dangerous": "Unsafe", "risky": "Unsafe",
                 "Safe": "Safe", "Unsafe": "Unsafe"}
POSITION_SYNONYMS = {norm_text(p): p for p in POSITIONS} | {
    "ahead": "front", "behind": "back", "rear": "back", "left front": "front-left",
    "right front": "front-right", "left rear": "back-left", "right rear": "back-right",
    "rear left": "back-left", "rear right": "back-right", "frontleft": "front-left",
    "frontright": "front-right", "backleft": "back-left", "backright": "back-right",
} | {p: p for p in POSITIONS}  # canonical values map to themselves (fast path of _lookup)


@dataclass
class ParsedOutput:
    """What one generation yielded.

    Attributes:
        json_ok: a JSON object was found and decoded.
        schema_valid: the object validates against the variant's pydantic model as it stands.
        fields: field name -> parsed value (normalised; trajectory = list of 6 (x, y) floats).
        failures: field name -> why it could not be read (every expected field is in exactly
            one of ``fields`` / ``failures``).
        error: the JSON-level error, or the first schema error, or None.
    """

    json_ok: bool = False
    schema_valid: bool = False
    fields: dict[str, Any] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)
    error: str | None = None
    critical_id: int | None = None
    leaf_min_ttc: dict[str, float | None] = field(default_factory=dict)
    trajectory_implausible: bool = False  # a waypoint beyond MAX_ABS_COORDINATE_M (rejected, counted)

    def get(self, name: str) -> Any:
        return self.fields.get(name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "json_ok": self.json_ok,
            "schema_valid": self.schema_valid,
            "error": self.error,
            "fields": self.fields,
            "failures": self.failures,
            "trajectory_implausible": self.trajectory_implausible,
        }


def _balanced_objects(text: str):
    """Yield each balanced top-level ``{...}`` substring (string- and escape-aware)."""
    i = 0
    n = len(text)
    while i < n:
        start = text.find("{", i)
        if start < 0:
            return
        depth, in_str, esc = 0, False, False
        end = None
        for j in range(start, n):
            ch = text[j]
            if in_str:
                if esc:
                    esc = False
                elif ch == "\\":
                    esc = True
                elif ch == '"':
                    in_str = False
            elif ch == '"':
                in_str = True
            elif ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
                if depth == 0:
                    end = j + 1
                    break
        if end is None:
            # Unbalanced from here: yield the rest so a caller can report it; stop.
            yield text[start:]
            return
        yield text[start:end]
        i = end


def extract_json(text: Any) -> tuple[dict[str, Any] | None, str | None]:
    """The answer's JSON object and None, or None and the reason. Never raises.

    Tries, in order: the whole text, each fenced code block, then each balanced ``{...}`` of
    the text; the first candidate that decodes to a JSON object wins.
    """
    if not isinstance(text, str):
        return None, f"generation is not a string ({type(text).__name__})"
    stripped = text.strip()
    if not stripped:
        return None, "empty generation"
    def candidates():  # lazily: the whole text decodes in the common case
        yield stripped
        for m in _FENCE.finditer(stripped):
            yield m.group(1).strip()
        yield from _balanced_objects(stripped)

    last_err = "no '{' in generation"
    for cand in candidates():
        try:
            obj = orjson.loads(cand)
        except orjson.JSONDecodeError:
            try:  # the standard library's message names line and column
                obj = json.loads(cand)
            except RecursionError:  # the depth guard: 100,000 brackets are an unparseable answer, never a crash
                last_err = "invalid JSON: nested deeper than the parser follows"
                continue
            except (json.JSONDecodeError, ValueError) as exc:
                if cand.startswith("{"):
                    last_err = f"invalid JSON: {exc}"
                continue
        if isinstance(obj, dict):
            return obj, None
        last_err = f"JSON is a {type(obj).__name__}, not an object"
    return None, last_err


def _to_float(value: Any) -> float | None:
    if type(value) is float:  # the common case first
        return value if math.isfinite(value) else None
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        out = float(value)
    elif isinstance(value, str):
        try:
            out = float(value.strip().rstrip("m").strip())
        except ValueError:
            return None
    else:
        return None
    return out if math.isfinite(out) else None


def _lookup(mapping: dict[str, str], value: Any) -> str | None:
    if type(value) is str:
        hit = mapping.get(value)  # a canonical value maps to itself (see the synonym tables)
        if hit is not None:
            return hit
    key = norm_text(value)
    return None if key is None else mapping.get(key)


def _parse_trajectory(value: Any, max_abs_m: float = MAX_ABS_COORDINATE_M
                      ) -> tuple[list[tuple[float, float]] | None, str | None, bool]:
    """``(points, error, implausible)``: 6 finite ``(x, y)`` within ``max_abs_m``, or the reason."""
    if not isinstance(value, list):
        return None, f"trajectory is not a list ({type(value).__name__})", False
    pts: list[tuple[float, float]] = []
    for k, p in enumerate(value):
        if isinstance(p, dict):
            p = [p.get("x"), p.get("y")]
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            return None, f"waypoint {k} is not an [x, y] pair: {p!r}"[:200], False
        x, y = _to_float(p[0]), _to_float(p[1])
        if x is None or y is None:
            return None, f"waypoint {k} has a non-finite or non-numeric coordinate: {p!r}"[:200], False
        if abs(x) > max_abs_m or abs(y) > max_abs_m:
            return None, f"waypoint {k} is implausible ({p!r} lies beyond {max_abs_m:g} m)"[:200], True
        pts.append((x, y))
    if len(pts) != NUM_WAYPOINTS:
        return None, f"trajectory has {len(pts)} waypoints, expected {NUM_WAYPOINTS}", False
    return pts, None, False


def _parse_leaves(value: Any, out: ParsedOutput) -> None:
    """Leaves keyed by their (short, long) pair; by list position where the pair is unreadable."""
    found: dict[str, tuple[Any, Any]] = {}
    if not isinstance(value, list):
        reason = "counterfactual_reasoning missing" if value is None else "counterfactual_reasoning is not a list"
        for name in LEAF_NAMES:
            out.failures[name] = reason
        return
    for k, leaf in enumerate(value):
        if not isinstance(leaf, dict):
            continue
        s, lo = _lookup(ACTION_SYNONYMS, leaf.get("short")), _lookup(ACTION_SYNONYMS, leaf.get("long"))
        if s is not None and lo is not None:
            name = f"leaf.{s}-{lo}"
        elif k < len(LEAF_NAMES):
            name = LEAF_NAMES[k]
        else:
            continue
        found.setdefault(name, (leaf.get("outcome"), leaf.get("min_ttc_s")))
    for name in LEAF_NAMES:
        if name not in found:
            out.failures[name] = "leaf missing"
            continue
        outcome = _lookup(RISK_SYNONYMS, found[name][0])
        if outcome is None:
            out.failures[name] = f"leaf outcome not Safe/Unsafe: {found[name][0]!r}"[:200]
        else:
            out.fields[name] = outcome
            out.leaf_min_ttc[name] = _to_float(found[name][1])


def parse_generation(text: Any, variant: str = "full", max_abs_coordinate_m: float = MAX_ABS_COORDINATE_M) -> ParsedOutput:
    """Parse one generation of ``variant`` into fields; every failure is recorded, nothing raises.

    Args:
        max_abs_coordinate_m: a waypoint with ``|x|`` or ``|y|`` beyond this is implausible: the
            trajectory is rejected (``failures["trajectory"]``) and flagged ``trajectory_implausible``.
    """
    check_variant(variant)
    out = ParsedOutput()
    expected = VARIANT_FIELDS[variant]
    obj, err = extract_json(text)
    if obj is None:
        out.error = err
        out.failures = {name: f"no JSON object: {err}" for name in expected}
        return out
    out.json_ok = True
    try:
        VARIANT_MODELS[variant].model_validate(obj)
        out.schema_valid = True
    except ValidationError as exc:
        first = exc.errors()[0] if exc.errors() else {}
        loc = ".".join(str(p) for p in first.get("loc", ()))
        out.error = f"schema: {exc.error_count()} error(s), first at {loc or '<root>'}: {first.get('msg', '')}"[:300]
    except Exception as exc:  # noqa: BLE001 - parsing never raises
        out.error = f"schema: {type(exc).__name__}: {exc}"[:300]
    _read_fields(obj, expected, out, max_abs_coordinate_m)
    return out


def parse_object(obj: dict[str, Any], variant: str = "full") -> ParsedOutput:
    """The fields of an already decoded answer object (a record's target), without schema check.

    The same readers and normalisation as :func:`parse_generation`, so truth and prediction are
    compared on equal terms; the JSON round trip is skipped.
    """
    out = ParsedOutput(json_ok=True, schema_valid=True)
    _read_fields(obj, VARIANT_FIELDS[check_variant(variant)], out, math.inf)
    return out


_LEAF_PAIRS = tuple(zip(LEAF_NAMES, LEAF_ORDER, strict=True))
_RISK_EXACT = ("Safe", "Unsafe")


def _number(value: Any) -> float | None:
    """A finite JSON number as float (not a bool, not a string), else None."""
    t = type(value)
    if t is float:
        return value if math.isfinite(value) else None
    if t is int:
        return float(value)
    return None


def read_canonical(obj: dict[str, Any], expected: tuple[str, ...], out: ParsedOutput, max_abs_m: float) -> bool:
    """Fast path of :func:`_read_fields` for an answer in the canonical form ``target_to_json`` writes
    (exact keys, leaves in order, closed-vocabulary values as written, numbers as numbers): the same
    fields the general reader gives, or False (nothing written) at the first deviation."""
    fields: dict[str, Any] = {}
    leaf_ttc: dict[str, float | None] = {}
    critical_id = None
    try:
        if "scene.weather" in expected:
            scene = obj["scene_description"]
            for name, key in (("scene.weather", "weather"), ("scene.time_of_day", "time_of_day"),
                              ("scene.road_layout", "road_layout")):
                v = scene[key]
                if type(v) is not str or (n := norm_text(v)) is None:
                    return False
                fields[name] = n
        if "critical.category" in expected:
            crit = obj["critical_objects"]
            if type(crit) is not list:
                return False
            if not crit:
                fields["critical.present"] = False
                fields.update(dict.fromkeys(STAGE2))
            else:
                first = crit[0]
                cat, pos, beh = first["category"], first["position"], first["behavior"]
                dist = _number(first["distance_m"])
                if type(cat) is not str or type(beh) is not str or pos not in POSITIONS or dist is None:
                    return False
                cat, beh = norm_text(cat), norm_text(beh)
                if cat is None or beh is None:
                    return False
                idv = _number(first.get("id"))
                critical_id = int(idv) if idv is not None and idv.is_integer() else None
                fields.update({"critical.present": True, "critical.category": cat, "critical.position": pos,
                               "critical.distance_m": dist, "critical.behavior": beh})
        if "risk.level" in expected:
            risk = obj["risk_estimation"]
            if risk["level"] not in _RISK_EXACT:
                return False
            fields["risk.level"] = risk["level"]
            fields["risk.min_ttc_s"] = _to_float(risk.get("min_ttc_s"))
        if LEAF_NAMES[0] in expected:
            leaves = obj["counterfactual_reasoning"]
            if type(leaves) is not list or len(leaves) != len(LEAF_NAMES):
                return False
            for (name, (short, long)), leaf in zip(_LEAF_PAIRS, leaves, strict=True):
                if leaf["short"] != short or leaf["long"] != long or leaf["outcome"] not in _RISK_EXACT:
                    return False
                fields[name] = leaf["outcome"]
                ttc = leaf.get("min_ttc_s")  # a finite float as it is (x - x == 0 only for finite x), else _to_float
                leaf_ttc[name] = ttc if type(ttc) is float and ttc - ttc == 0.0 else _to_float(ttc)
        plan = obj["action_planning"]
        if "meta.short" in expected:
            meta = plan["meta_action"]
            if meta["short"] not in ACTIONS or meta["long"] not in ACTIONS:
                return False
            fields["meta.short"], fields["meta.long"] = meta["short"], meta["long"]
        traj = plan["trajectory"]
        if type(traj) is not list or len(traj) != NUM_WAYPOINTS:
            return False
        pts = []
        for p in traj:
            if type(p) is not list or len(p) != 2:
                return False
            x, y = p
            if type(x) is not float or type(y) is not float or x - x != 0.0 or y - y != 0.0:  # two finite floats: as they are
                x, y = _number(x), _number(y)
                if x is None or y is None:
                    return False
            if abs(x) > max_abs_m or abs(y) > max_abs_m:
                return False
            pts.append((x, y))
        fields[TRAJECTORY] = pts
    except (KeyError, TypeError, AttributeError):
        return False
    out.fields.update(fields)
    out.leaf_min_ttc.update(leaf_ttc)
    out.critical_id = critical_id
    return True


def _read_fields(obj: dict[str, Any], expected: tuple[str, ...], out: ParsedOutput, max_abs_m: float) -> None:
    if read_canonical(obj, expected, out, max_abs_m):
        return
    read_general(obj, expected, out, max_abs_m)


def read_general(obj: dict[str, Any], expected: tuple[str, ...], out: ParsedOutput, max_abs_m: float) -> None:
    """Read every expected field of an answer not in the canonical form (e.g. one object instead of the
    critical-object list, position synonyms, numbers written as strings) into ``out``, field by field:
    a field that cannot be read is a failure of its own and the others are still read."""

    def section(key: str) -> dict[str, Any] | None:
        sec = obj.get(key)
        return sec if isinstance(sec, dict) else None

    if "scene.weather" in expected:
        scene = section("scene_description")
        for name in STAGE1:
            key = name.split(".", 1)[1]
            val = norm_text(scene.get(key)) if scene else None
            if val is None:
                out.failures[name] = "scene_description missing" if scene is None else f"{key} missing or not a string"
            else:
                out.fields[name] = val
    if "critical.category" in expected:
        crit = obj.get("critical_objects")
        if isinstance(crit, dict):  # a single object instead of a list
            crit = [crit]
        if not isinstance(crit, list):
            for name in STAGE2:
                out.failures[name] = "critical_objects missing or not a list"
        elif not crit:
            out.fields["critical.present"] = False
            for name in STAGE2:
                out.fields[name] = None  # "no critical object" is a readable answer
        elif not isinstance(crit[0], dict):
            for name in STAGE2:
                out.failures[name] = "critical_objects[0] is not an object"
        else:
            first = crit[0]
            out.fields["critical.present"] = True
            idv = _to_float(first.get("id"))
            out.critical_id = int(idv) if idv is not None and idv.is_integer() else None
            readers = {
                "critical.category": norm_text(first.get("category")),
                "critical.position": _lookup(POSITION_SYNONYMS, first.get("position")),
                "critical.distance_m": _to_float(first.get("distance_m")),
                "critical.behavior": norm_text(first.get("behavior")),
            }
            for name, val in readers.items():
                if val is None:
                    out.failures[name] = f"{name.split('.', 1)[1]} missing or unreadable: {first.get(name.split('.', 1)[1])!r}"[:200]
                else:
                    out.fields[name] = val
    if "risk.level" in expected:
        risk = section("risk_estimation")
        level = _lookup(RISK_SYNONYMS, risk.get("level")) if risk else None
        if level is None:
            out.failures["risk.level"] = "risk_estimation missing" if risk is None else f"level not Safe/Unsafe: {risk.get('level')!r}"[:200]
        else:
            out.fields["risk.level"] = level
        if risk is not None:
            out.fields["risk.min_ttc_s"] = _to_float(risk.get("min_ttc_s"))
    if LEAF_NAMES[0] in expected:
        _parse_leaves(obj.get("counterfactual_reasoning"), out)
    plan = section("action_planning")
    if "meta.short" in expected:
        meta = plan.get("meta_action") if plan else None
        meta = meta if isinstance(meta, dict) else None
        for name in STAGE5_META:
            key = name.split(".", 1)[1]
            val = _lookup(ACTION_SYNONYMS, meta.get(key)) if meta else None
            if val is None:
                out.failures[name] = "meta_action missing" if meta is None else f"{key} not one of {ACTIONS}: {meta.get(key)!r}"[:200]
            else:
                out.fields[name] = val
    traj_val = plan.get("trajectory") if plan else None
    if traj_val is None and plan is None:
        out.failures[TRAJECTORY] = "action_planning missing"
    else:
        traj, terr, implausible = _parse_trajectory(traj_val, max_abs_m)
        out.trajectory_implausible = implausible
        if traj is None:
            out.failures[TRAJECTORY] = terr or "trajectory unreadable"
        else:
            out.fields[TRAJECTORY] = traj
