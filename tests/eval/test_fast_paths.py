"""The scorer's fast paths give exactly what their plain reference paths give (bit for bit).

``prepare_record`` / ``prepare_safety`` read a record in one lean pass and fall back to
``prepare_record_reference`` / ``prepare_safety_reference`` on anything unusual; the safety scores
judge only readable plans; the bootstrap takes NaN-free columns' quantiles in one call. Each is
compared with the reference on the fixture records and on crafted variants of them (nulls, missing
blocks, odd classes, static props, no actors, malformed fields).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from ccot.eval.aggregate import _column_quantiles
from ccot.eval.protocol import SafetyConfig, resolve_metrics
from ccot.eval.safety import prepare_safety, prepare_safety_reference, safety_scores
from ccot.eval.score import prepare_record, prepare_record_reference
from ccot.idm import IDMParams
from ccot.labels.rollout import FollowerRule


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and a != a:
        return b != b
    return type(a) is type(b) and a == b


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except Exception as exc:  # noqa: BLE001 - the error itself is compared
        return "error", f"{type(exc).__name__}: {exc}"


def _variants(records):
    """The fixture records and crafted variants that exercise every branch of the readers."""
    out = [copy.deepcopy(r) for r in records]
    base = next(r for r in records if len(r["labels"]["actors_future"]) >= 2)

    def variant(edit):
        r = copy.deepcopy(base)
        edit(r, r["labels"], r["labels"]["actors_future"])
        out.append(r)

    variant(lambda r, lab, act: act[0]["rollout"][3].__setitem__(0, None))  # a null pose in the log replay
    variant(lambda r, lab, act: act[0]["poses"][2].__setitem__(1, None))  # a null waypoint pose
    variant(lambda r, lab, act: act[0].__setitem__("state_t", None))  # unknown state at t
    variant(lambda r, lab, act: act[0].__setitem__("counted", False))
    variant(lambda r, lab, act: act[1].update(category="pedestrian", is_static=False))
    variant(lambda r, lab, act: act[1].update(category="car", is_static=True))
    variant(lambda r, lab, act: act[0].update(follower=True, speeds=[5.0] * 31))
    variant(lambda r, lab, act: act[0].update(follower=True, speeds=[5.0] * 30))  # wrong length: an error
    variant(lambda r, lab, act: act[0].__setitem__("extrapolated", [1, 0, "", None, True, 2.0]))
    variant(lambda r, lab, act: lab.__setitem__("actors_future", []))
    variant(lambda r, lab, act: lab.pop("safety"))
    variant(lambda r, lab, act: lab["safety"].__setitem__("mode", "cv_ttc"))
    variant(lambda r, lab, act: lab.pop("expert_rollout"))
    variant(lambda r, lab, act: lab.__setitem__("leaves", []))
    variant(lambda r, lab, act: act[0]["rollout"].pop())  # 29 steps: an error
    variant(lambda r, lab, act: act[0]["size_m"].__setitem__(slice(None), [4.0]))
    variant(lambda r, lab, act: lab.__setitem__("waypoint_times_s", [0.5, 1.0, 1.5, 2.0, 2.5]))
    variant(lambda r, lab, act: lab.__setitem__("waypoint_times_s", [1, 2, 3, 4, 5, 6]))
    variant(lambda r, lab, act: lab.__setitem__("ego_size_m", None))
    variant(lambda r, lab, act: lab.__setitem__("expert_future", None))
    variant(lambda r, lab, act: r.pop("target"))
    return out


def test_prepare_safety_fast_path_equals_the_labellers_reference(records):
    cfg = SafetyConfig()
    for rec in _variants(records):
        fast, ref = _outcome(prepare_safety, rec, cfg), _outcome(prepare_safety_reference, rec, cfg)
        assert fast[0] == ref[0] and _same(fast[1], ref[1]), (rec.get("_fixture"), fast, ref)


@pytest.mark.parametrize("metrics", [None, {"preset": "vad"}, {"preset": "stp3"},
                                     {"collision": {"classes": "all", "include_static": False}},
                                     {"safety": {"enabled": False}}])
def test_prepare_record_fast_path_equals_the_reference(records, metrics):
    cfg = resolve_metrics(metrics)
    for rec in _variants(records):
        fast, ref = _outcome(prepare_record, rec, cfg), _outcome(prepare_record_reference, rec, cfg)
        assert fast[0] == ref[0] and _same(fast[1], ref[1]), (rec.get("_fixture"), fast, ref)


def test_unreadable_plans_score_as_when_judged_with_the_rest(records):
    """Skipping the contact test of unreadable plans changes no number of any plan."""
    rng = np.random.default_rng(3)
    cfg = SafetyConfig()
    recs = [prepare_safety(r, cfg) for r in records] * 3
    wp = np.stack([np.asarray(r["labels"]["expert_future"]) * rng.uniform(0.3, 1.3) + rng.normal(0, 0.5, (6, 2))
                   for r in records * 3])
    parsed = rng.random(len(recs)) < 0.6
    got = safety_scores(recs, wp, parsed, cfg, IDMParams(), FollowerRule())
    every = safety_scores(recs, wp, np.ones(len(recs), dtype=bool), cfg, IDMParams(), FollowerRule())
    for key, v in got.items():
        assert np.array_equal(v[parsed], every[key][parsed], equal_nan=True), key
    bad = ~parsed
    assert (got["plan_contact"][bad] == 1).all() and (got["pdm_score_no_dac"][bad] == 0).all()
    assert np.array_equal(np.isfinite(got["mitigation"][bad]), np.isfinite(every["mitigation"][bad]))
    for key in ("ref_impact_speed_mps", "expert_progress_m"):  # the record's own references
        assert np.array_equal(got[key][bad], every[key][bad], equal_nan=True), key
    for key in ("plan_contact_s", "plan_contact_actor_id", "impact_speed_mps", "plan_progress_m"):
        assert np.isnan(got[key][bad]).all(), key


def test_column_quantiles_equal_nanquantile():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1000, 40))
    x[rng.random(x.shape) < 0.05] = np.nan
    x[:, :10] = rng.normal(size=(1000, 10))  # NaN-free columns
    x[:, 10] = np.nan  # an all-NaN column
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        ref = [np.nanquantile(x, q, axis=0) for q in (0.025, 0.975)]
    with pytest.warns(RuntimeWarning):
        got = _column_quantiles(x, (0.025, 0.975))
    for g, r in zip(got, ref, strict=True):
        assert np.array_equal(g, r, equal_nan=True)


def test_the_fast_paths_read_ordinary_records_themselves(records):
    """The comparisons above are not vacuous: ordinary records never need the fallback."""
    from ccot.eval.safety import _prepare_safety_fast
    from ccot.eval.score import _prepare_record_fast

    cfg = resolve_metrics(None)
    for rec in records:
        assert _same(_prepare_record_fast(rec, cfg), prepare_record_reference(rec, cfg))
        if rec["labels"].get("safety", {}).get("mode") == "rollout":
            assert _same(_prepare_safety_fast(rec, cfg.safety), prepare_safety_reference(rec, cfg.safety))
