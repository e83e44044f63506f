"""The Failures tab on a real studio: an evaluation's worst instances, opening one in Compare with its prompt,
the breakdown and fixed / broken views, and the worst frames sent to a session the Session tab steps through."""

from __future__ import annotations

import numpy as np
import pytest

from backend.evaluation.runner import EvaluationConfig, evaluate_dataset
from repsam_ui.failures_panel import attribute_figure, scatter_figure, worst_table


def _evaluate(engine, data_root, models=("sam-tiny",)):
    specs = {e.name: (str(e.run_dir) if e.run_dir else e.base) for e in engine.list_models()}
    cfg = EvaluationConfig(models=tuple(specs[m] for m in models), labels=models,
                           dataset=str(data_root / "transparent"), split=None, prompt="both",
                           out=str(engine.evaluations_dir / "t"), min_area_px=16)
    return evaluate_dataset(cfg)


def test_worst_instance_opens_in_compare_and_goes_to_a_session(studio, connect, engine, data_root):
    models = ("sam-tiny", "sam-tiny+lora")
    summary = _evaluate(engine, data_root, models)
    assert [e.name for e in engine.evaluations()] == ["t"] and engine.evaluations()[0].complete
    b, ui = connect()
    after = studio.events.last_seq
    ui.failures.refresh()
    ev = studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=after, timeout=60)
    recs = engine.evaluation_records("t", model="sam-tiny", prompt="point")
    assert ev.data["rows"] == len(recs) > 0
    assert f"| {recs[0]['iou']:.3f} |" in ui.failures.table.content  # worst first
    assert ui.failures.scatter.visible  # two models: the fixed / broken view is drawn
    # filter by material: only glass-like rows remain, the table says so
    material = summary["bins"]["material"][0]
    ui.failures.attr.value = "material"
    studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=ev.seq, timeout=30,
                       where=lambda e: material in ui.failures.bin.options)
    ev = studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=ev.seq, timeout=30)
    ui.failures.bin.value = material
    ev = studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=ev.seq, timeout=30,
                            where=lambda e: e.data["rows"] < len(recs) or len(summary["bins"]["material"]) == 1)
    assert all(r["material"] == material for r in ui.failures.filtered())
    ui.failures.attr.value = "(none)"
    studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=ev.seq, timeout=30)
    # open the worst instance: its frame loads, its prompt is set, every compared model segments it
    ui.failures.pick.value = ui.failures.pick.options[0]
    after = studio.events.last_seq
    r = ui.failures.open_selected()
    opened = studio.events.wait("failure_opened", client_id=ui.client.client_id, after=after, timeout=30)
    loaded = studio.events.wait("cloud_sent", client_id=ui.client.client_id, after=after, timeout=60)
    assert loaded.data["index"] == opened.data["index"] == engine.frame_index(data_root / "transparent", r["frame_id"])
    masks = studio.events.wait("masks", client_id=ui.client.client_id, after=loaded.seq, timeout=120)
    assert set(masks.data["models"]) >= {"sam-tiny"}
    assert np.allclose(ui.state.prompt.points[0], r["point"])
    # the worst frames go to a session; the Session tab opens the first one not yet annotated
    ui.failures.n_worst.value = 1
    name = ui.failures.send_worst()
    ui.session.open(name)
    assert len(ui.session.session.todo) == 1 and ui.session.next_btn.visible
    after = studio.events.last_seq
    index = ui.session.open_next()
    assert index == engine.frame_index(data_root / "transparent", recs[0]["frame_id"])
    assert studio.events.wait("cloud_sent", client_id=ui.client.client_id, after=after, timeout=60).data["index"] == index


def test_figures_and_table_are_built_from_the_records():
    summary = {"bins": {"area_px": ["< 256", ">= 16384"]},
               "by": {"area_px": {"a": {"point": {"< 256": {"n": 2, "iou": 0.2}, ">= 16384": {"n": 1, "iou": 0.9}}}}}}
    fig = attribute_figure(summary, "area_px", "point")
    assert list(fig.data[0].x) == ["< 256", ">= 16384"] and list(fig.data[0].y) == [0.2, 0.9]
    fb = {"pairs": [(0.2, 0.8, ("d", 0, 1)), (0.9, 0.3, ("d", 1, 2))], "better": 1, "worse": 1, "fixed": 1,
          "broken": 1}
    sc = scatter_figure(fb, "a", "b")
    assert list(sc.data[1].x) == [0.2, 0.9] and "fixed 1" in sc.layout.title.text
    rows = [{"frame_id": "000001", "instance_id": 3, "iou": 0.1, "bf1": 0.2, "area_px": 50, "depth_valid": 0.0,
             "material": "glass"}]
    assert "| 0 | 000001 | 3 | 0.100 |" in worst_table(rows) and "No instance" in worst_table([])


def test_click_effort_is_shown_and_an_objects_clicks_replay_in_the_viewport(studio, connect, engine, data_root):
    from backend.training.metrics import iou

    cfg = EvaluationConfig(models=("sam-tiny",), dataset=str(data_root / "tabletop"), split=None, prompt="clicks",
                           max_clicks=3, max_frames=1, out=str(engine.evaluations_dir / "c"), min_area_px=16)
    summary = evaluate_dataset(cfg)
    b, ui = connect()
    after = studio.events.last_seq
    ui.failures.refresh()
    studio.events.wait("failures_drawn", client_id=ui.client.client_id, after=after, timeout=60)
    view = ui.failures.effort
    assert ui.failures.prompt.value == "clicks" and view.folder.visible
    st = summary["effort"]["overall"]["sam-tiny"]
    assert f"| sam-tiny | {st['n']} | {st['noc85']:.2f} | {st['noc90']:.2f} |" in view.table.content
    assert list(view.plot.figure.data[-1].y) == st["miou_at"]  # the mIoU-vs-clicks curve
    rec = view._rows[0]
    assert all(rec["noc90"] >= r["noc90"] for r in view._rows)  # costliest first
    view.pick.value = view.pick.options[0]
    after = studio.events.last_seq
    view.replay_selected()
    steps = [studio.events.wait("replay_click", client_id=ui.client.client_id, after=after, timeout=120,
                                where=lambda e, k=k: e.data["k"] == k) for k in range(1, len(rec["clicks"]) + 1)]
    assert [[s.data["x"], s.data["y"], int(s.data["positive"])] for s in steps] == rec["clicks"]
    frame = ui.state.frame
    gt = frame.instances == rec["instance_id"]
    mask = ui.state.results["sam-tiny"].mask
    assert iou(mask, gt) == pytest.approx(rec["ious"][len(rec["clicks"]) - 1], abs=1e-4)  # the record's last IoU
