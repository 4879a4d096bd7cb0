"""ccot viz: one PNG per sample beside the cameras, an index.html linking them; fast."""

from __future__ import annotations

import json
import time

import pytest
from PIL import Image

from ccot.config import compose
from ccot.eval.io import append_generations
from ccot.eval.score import score_generations
from ccot.eval.viz import front_images_at_t, prompt_histories, run
from ccot.labels.prompt import answer_text


def test_prompt_histories_and_camera_paths(by_name):
    rec = by_name["accident_leaf"]
    ego, actors = prompt_histories(rec)
    shown = {a["id"]: a["history"] for a in rec["inputs"]["actors"]}
    assert ego.shape == (16, 2) and set(actors) == set(shown)
    aid = next(iter(shown))
    assert actors[aid][-1].tolist() == pytest.approx(shown[aid][-1], abs=0.01)
    cams = front_images_at_t(rec)
    assert [next(p for p in c.split("/") if p.startswith("Camera_")) for c in cams] == [
        "Camera_FrontLeft", "Camera_Front", "Camera_FrontRight"]
    assert all(c.endswith(f"{rec['frame']:03d}.jpg") for c in cams)


def test_viz_writes_pngs_and_index(records, tmp_path):
    for rec in records:  # real camera images for the last time step, the rest missing (placeholders)
        for path in front_images_at_t(rec):
            p = tmp_path / "img" / path
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.new("RGB", (160, 90), (90, 120, 160)).save(p)
        for m in rec["messages"]:
            for it in m["content"]:
                if it.get("type") == "image":
                    it["image"] = str(tmp_path / "img" / it["image"])
    data = tmp_path / "data"
    data.mkdir()
    (data / "val.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    ev = tmp_path / "eval"
    gens = {r["id"]: answer_text(r, "full") for r in records}
    gens[records[1]["id"]] = "garbage"
    append_generations(ev / "generations.jsonl", [{"id": k, "text": v} for k, v in gens.items()])
    from ccot.eval.evaluate import score_and_write

    score_and_write(records, gens, ev, {})
    out = tmp_path / "viz"
    cfg = compose("viz", [f"dataset={data}", f"eval_dir={ev}", f"out_dir={out}", "select=errors"])
    t0 = time.time()
    assert run(cfg) == 0
    assert time.time() - t0 < 20
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == len(records) and all(Image.open(p).size[0] > 500 for p in pngs)
    index = (out / "index.html").read_text()
    assert index.count("<tr>") == len(records) + 1 and all(p.name in index for p in pngs)
    assert index.index(records[1]["id"]) < index.index(records[0]["id"])  # errors first
    _, s = score_generations(records, gens)
    assert s["n"] == len(records)
