"""The five-stage C-CoT target: the single source of its JSON keys, order and values.

``CCoTTarget`` is the ``full`` variant. The paper's ablations are derived from it by
:func:`target_for_variant`; :func:`target_to_json` is the one serialiser (compact, numbers with
2 decimals), used for the assistant turn of training records and by every baseline.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ccot.constants import NUM_WAYPOINTS

Action = Literal["acc", "main", "dec"]
RiskLevel = Literal["Safe", "Unsafe"]
Position = Literal["front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right"]


ACTIONS: tuple[str, ...] = ("acc", "main", "dec")
# Fixed order of the 9 leaves: short-term action major, long-term minor.
LEAF_ORDER: tuple[tuple[str, str], ...] = tuple((s, lo) for s in ACTIONS for lo in ACTIONS)


def leaves_in_order(labels: dict[str, Any]) -> list[dict[str, Any]]:
    """``labels.leaves`` in :data:`LEAF_ORDER` (a repeated pair: its last leaf).

    Raises:
        KeyError: a leaf of the tree is missing (the message names its pair).
    """
    by_pair = {(lf["short"], lf["long"]): lf for lf in labels["leaves"]}
    return [by_pair[pair] for pair in LEAF_ORDER]
POSITIONS: tuple[str, ...] = ("front", "front-left", "left", "back-left", "back", "back-right", "right", "front-right")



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


STAGES: tuple[str, ...] = ("scene", "critical", "risk", "counterfactual", "meta_action", "trajectory")
_STAGE_KEYS = {"scene": "scene_description", "critical": "critical_objects", "risk": "risk_estimation",
               "counterfactual": "counterfactual_reasoning"}


@dataclass(frozen=True)
class VariantSpec:
    """One answer format: its schema, the C-CoT stages its answer holds, its task prompt and its name.

    The registry :data:`VARIANT_SPECS` is the one place a variant is defined: the prompts
    (``prompts/task_<name>.txt``), the answer projection (:func:`target_for_variant`), the parser's
    expectations (``ccot.scoring.parse``) and the tables' row names read it.
    """

    name: str
    model: type[_Strict]
    stages: tuple[str, ...]  # a subsequence of STAGES
    label: str  # the paper's Table 2 row

    @property
    def template(self) -> str:
        return f"task_{self.name}"


VARIANT_SPECS: dict[str, VariantSpec] = {
    "full": VariantSpec("full", CCoTTarget, STAGES, "Full Model"),
    "wo_cot": VariantSpec("wo_cot", WoCotTarget, ("meta_action", "trajectory"), "w/o CoT"),
    "wo_cf": VariantSpec("wo_cf", WoCfTarget, ("scene", "critical", "risk", "meta_action", "trajectory"),
                         "w/o Counterfactual Reasoning"),
    "wo_meta": VariantSpec("wo_meta", WoMetaTarget, ("scene", "critical", "risk", "counterfactual", "trajectory"),
                           "w/o Meta-Action Abstraction"),
}
VARIANTS: tuple[str, ...] = tuple(VARIANT_SPECS)
VARIANT_MODELS: dict[str, type[_Strict]] = {name: spec.model for name, spec in VARIANT_SPECS.items()}


def check_variant(variant: str) -> str:
    if variant not in VARIANT_SPECS:
        raise ValueError(f"unknown target variant {variant!r}; expected one of {list(VARIANT_SPECS)}")
    return variant


def target_for_variant(full_target: dict[str, Any], variant: str) -> dict[str, Any]:
    """Derive an ablation's target dict from the ``full`` target dict: the variant's stages, in order."""
    stages = VARIANT_SPECS[check_variant(variant)].stages
    full = CCoTTarget.model_validate(full_target).model_dump(mode="json")
    out = {_STAGE_KEYS[s]: full[_STAGE_KEYS[s]] for s in stages if s in _STAGE_KEYS}
    plan = full["action_planning"]
    out["action_planning"] = ({"meta_action": plan["meta_action"]} if "meta_action" in stages else {}) | {
        "trajectory": plan["trajectory"]}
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
# labeller's free-text values are a few words, it names one critical object (or none), and its
# numbers (metres, seconds, actor ids) are far inside these ranges.
MAX_TEXT_CHARS = 40
MAX_CRITICAL_OBJECTS = 4
MAX_ABS_NUMBER = 10_000.0
MAX_ABS_INTEGER = 10**9


def _bound(node: Any) -> None:
    if isinstance(node, dict):
        kind = node.get("type")
        if kind == "string" and not {"enum", "const"} & set(node):
            node.setdefault("maxLength", MAX_TEXT_CHARS)
        elif kind in ("number", "integer"):
            limit = MAX_ABS_NUMBER if kind == "number" else MAX_ABS_INTEGER
            node.setdefault("minimum", -limit)
            node.setdefault("maximum", limit)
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
    a string, a list or a number: free-text strings at most :data:`MAX_TEXT_CHARS` characters,
    ``critical_objects`` at most :data:`MAX_CRITICAL_OBJECTS` entries, numbers within
    ``±MAX_ABS_NUMBER`` and integers within ``±MAX_ABS_INTEGER`` (which grammar engines such as
    xgrammar turn into a bounded number of digits).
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
