"""The five-stage C-CoT target: the single source of its JSON keys, order and values.

``CCoTTarget`` is the ``full`` variant. The paper's ablations are derived from it by
:func:`target_for_variant`; :func:`target_to_json` is the one serialiser (compact, numbers with
2 decimals), used for the assistant turn of training records and by every baseline.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Action = Literal["acc", "main", "dec"]
RiskLevel = Literal["Safe", "Unsafe"]
Position = Literal["front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right"]
Variant = Literal["full", "wo_cot", "wo_cf", "wo_meta"]

ACTIONS: tuple[str, ...] = ("acc", "main", "dec")
# Fixed order of the 9 leaves: short-term action major, long-term minor.
LEAF_ORDER: tuple[tuple[str, str], ...] = tuple((s, lo) for s in ACTIONS for lo in ACTIONS)
POSITIONS: tuple[str, ...] = ("front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right")
VARIANTS: tuple[str, ...] = ("full", "wo_cot", "wo_cf", "wo_meta")
NUM_WAYPOINTS = 6
WAYPOINT_DT_S = 0.5  # [s] between waypoints: 0.5 ... 3.0 s


def _round2(value: float | None) -> float | None:
    return None if value is None else round(float(value), 2)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SceneDescription(_Strict):
    weather: str  # e.g. "rain" (normalised, see ccot.labels.scene)
    time_of_day: str  # "noon" | "sunset" | "night"
    road_layout: str  # "four-way junction" | "three-way junction"


class CriticalObject(_Strict):
    id: int
    category: str
    position: Position
    distance_m: float
    behavior: str

    _r = field_validator("distance_m")(lambda v: _round2(v))


class RiskEstimation(_Strict):
    level: RiskLevel
    min_ttc_s: float | None  # None = no collision within the horizon

    _r = field_validator("min_ttc_s")(lambda v: _round2(v))


class LeafOutcome(_Strict):
    short: Action
    long: Action
    outcome: RiskLevel
    min_ttc_s: float | None

    _r = field_validator("min_ttc_s")(lambda v: _round2(v))


class MetaAction(_Strict):
    short: Action
    long: Action


class ActionPlanning(_Strict):
    meta_action: MetaAction
    trajectory: list[tuple[float, float]] = Field(min_length=NUM_WAYPOINTS, max_length=NUM_WAYPOINTS)

    @field_validator("trajectory")
    @classmethod
    def _round_points(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        return [(round(float(x), 2), round(float(y), 2)) for x, y in v]


class TrajectoryOnly(_Strict):
    trajectory: list[tuple[float, float]] = Field(min_length=NUM_WAYPOINTS, max_length=NUM_WAYPOINTS)

    _r = field_validator("trajectory")(ActionPlanning._round_points.__func__)


class CCoTTarget(_Strict):
    """The ``full`` five-stage target."""

    scene_description: SceneDescription
    critical_objects: list[CriticalObject]
    risk_estimation: RiskEstimation
    counterfactual_reasoning: list[LeafOutcome] = Field(min_length=9, max_length=9)
    action_planning: ActionPlanning

    @field_validator("counterfactual_reasoning")
    @classmethod
    def _fixed_leaf_order(cls, v: list[LeafOutcome]) -> list[LeafOutcome]:
        order = tuple((leaf.short, leaf.long) for leaf in v)
        if order != LEAF_ORDER:
            raise ValueError(f"counterfactual_reasoning must list the 9 leaves in the order {LEAF_ORDER}, got {order}")
        return v


class WoCotTarget(_Strict):
    """``wo_cot``: only the meta-action and trajectory."""

    action_planning: ActionPlanning


class WoCfTarget(_Strict):
    """``wo_cf``: scene, critical object, risk, then planning (no counterfactual stage)."""

    scene_description: SceneDescription
    critical_objects: list[CriticalObject]
    risk_estimation: RiskEstimation
    action_planning: ActionPlanning


class WoMetaTarget(_Strict):
    """``wo_meta``: stages 1-4, then the trajectory without a meta-action."""

    scene_description: SceneDescription
    critical_objects: list[CriticalObject]
    risk_estimation: RiskEstimation
    counterfactual_reasoning: list[LeafOutcome] = Field(min_length=9, max_length=9)
    action_planning: TrajectoryOnly


VARIANT_MODELS: dict[str, type[_Strict]] = {
    "full": CCoTTarget,
    "wo_cot": WoCotTarget,
    "wo_cf": WoCfTarget,
    "wo_meta": WoMetaTarget,
}


def check_variant(variant: str) -> str:
    if variant not in VARIANT_MODELS:
        raise ValueError(f"unknown target variant {variant!r}; expected one of {list(VARIANT_MODELS)}")
    return variant


def target_for_variant(full_target: dict[str, Any], variant: str) -> dict[str, Any]:
    """Derive an ablation's target dict from the ``full`` target dict (key order preserved)."""
    check_variant(variant)
    full = CCoTTarget.model_validate(full_target).model_dump(mode="json")
    if variant == "full":
        return full
    if variant == "wo_cot":
        return {"action_planning": full["action_planning"]}
    if variant == "wo_cf":
        return {k: v for k, v in full.items() if k != "counterfactual_reasoning"}
    out = dict(full)
    out["action_planning"] = {"trajectory": full["action_planning"]["trajectory"]}
    return out


def target_to_json(target: dict[str, Any] | BaseModel, variant: str = "full") -> str:
    """Serialise a target of ``variant`` as the assistant text: compact JSON, 2-decimal numbers.

    The dict is validated against the variant's model first, so nothing off-schema is written.
    """
    model = VARIANT_MODELS[check_variant(variant)]
    data = target.model_dump(mode="json") if isinstance(target, BaseModel) else target
    validated = model.model_validate(data).model_dump(mode="json")
    return json.dumps(validated, separators=(",", ":"), ensure_ascii=False)


# Bounds of the decoding schema (json_schema), so that constrained decoding always ends: the
# labeller's free-text values are a few words, and it names one critical object (or none).
MAX_TEXT_CHARS = 40
MAX_CRITICAL_OBJECTS = 4


def _bound(node: Any) -> None:
    if isinstance(node, dict):
        if node.get("type") == "string" and not {"enum", "const"} & set(node):
            node.setdefault("maxLength", MAX_TEXT_CHARS)
        for value in node.values():
            _bound(value)
    elif isinstance(node, list):
        for value in node:
            _bound(value)


def json_schema(variant: str = "full") -> dict[str, Any]:
    """JSON schema of a variant (for structured decoding backends).

    Pydantic's schema of the variant's model, with the one rule its validator adds made explicit:
    ``counterfactual_reasoning`` is the 9 leaves in :data:`LEAF_ORDER` (``prefixItems``, each
    leaf's ``short`` / ``long`` a ``const``), so a decoder constrained by it can only write
    answers the model validates; and bounded, so that such a decoder cannot write forever inside
    a string or a list: free-text strings at most :data:`MAX_TEXT_CHARS` characters,
    ``critical_objects`` at most :data:`MAX_CRITICAL_OBJECTS` entries.
    """
    schema = VARIANT_MODELS[check_variant(variant)].model_json_schema()
    _bound(schema)
    objects = schema.get("properties", {}).get("critical_objects")
    if objects is not None:
        objects["maxItems"] = MAX_CRITICAL_OBJECTS
    leaves = schema.get("properties", {}).get("counterfactual_reasoning")
    if leaves is not None:
        leaf = schema["$defs"]["LeafOutcome"]
        leaves.pop("items", None)
        leaves["prefixItems"] = [
            {**leaf, "properties": {**leaf["properties"], "short": {"const": s}, "long": {"const": lo}}}
            for s, lo in LEAF_ORDER
        ]
        leaves["items"] = False
    return schema
