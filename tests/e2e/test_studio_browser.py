"""End-to-end: the studio in real headless Chromium (see conftest.py). Small scenes keep CI fast."""

from __future__ import annotations

import pytest
from pycocotools.coco import COCO

from backend.jobs import kind_names
from tests.helpers import largest_object_point

pytestmark = pytest.mark.browser


def _click_object(tab, *, tries=3):
    """Click the largest object's middle; a click computed from a camera the browser was still settling (seen on a
    loaded CI host: the studio reported a click that hit nothing) is computed again from the settled camera."""
    i, obj = largest_object_point(tab.ui)
    for _ in range(tries):
        tab.wait_camera()
        x, y = tab.canvas_xy(tab.ui.state.cloud.points[i])
        after = tab.studio.events.last_seq
        if tab.click_scene(x, y).data.get("hit") != "none":
            break
    ev = tab.studio.events.wait("click", client_id=tab.cid, after=after, timeout=60)
    return ev, obj, after


def test_page_loads_and_the_point_cloud_mounts(open_tab):
    tab = open_tab()
    tab.wait_mounted("/rgbd_cam/points")
    tab.wait_mounted("/rgbd_cam/image")
    for name in ("Scene", "CKA", "Compare", "Jobs", "Session"):
        assert tab.page.get_by_role("tab", name=name).count() == 1
    assert "tabletop" in tab.page.inner_text("body")
    tab.shot("e2e_loaded")


def test_click_in_the_scene_prompts_the_clicked_object(open_tab):
    tab = open_tab()
    tab.wait_mounted()
    ev, obj, after = _click_object(tab)
    px = tab.ui.state.prompt.points[0]
    assert tab.ui.state.frame.instances[int(px[1]), int(px[0])] == obj  # the click landed on that object
    masks = tab.studio.events.wait("masks", client_id=tab.cid, after=after, timeout=120)
    assert masks.data["models"] and all(a > 0 for a in masks.data["areas"].values())
    tab.open_tab("Compare")
    tab.page.wait_for_function("() => document.body.innerText.includes('IoU')")
    tab.shot("e2e_masks")


def test_masks_appear_as_large_panels_in_the_viewport(open_tab):
    """After a click the viewport shows one labelled panel per model and the ground truth (/compare/<model>)."""
    tab = open_tab()
    tab.wait_mounted()
    _, _, after = _click_object(tab)
    ev = tab.studio.events.wait("compare_view", client_id=tab.cid, after=after, timeout=120,
                                where=lambda e: bool(e.data["panels"]))
    models = tab.ui.state.selected_models
    assert ev.data["panels"] == [*models, "ground-truth"] and len(models) == 3
    for name in ev.data["panels"]:
        tab.wait_mounted(f"/compare/{name}")
    tab.page.wait_for_timeout(1500)  # the camera turns to the panels
    tab.shot("e2e_compare_viewport")
    tab.ui.compare.in_viewport.value = False  # the toggle removes them and turns back to the cloud
    tab.page.wait_for_function(
        f"() => !window.__viserMutable.nodeRefFromName['/compare/{models[0]}']", timeout=60_000)


def test_second_page_keeps_its_own_prompts_and_masks(open_tab):
    a = open_tab()
    b = open_tab()
    a.wait_mounted()
    b.wait_mounted()
    _click_object(a)
    after = b.studio.events.last_seq
    b.ui.scene.frame.value = 1  # b looks at another frame meanwhile
    b.studio.events.wait("cloud_sent", client_id=b.cid, after=after, timeout=60)
    assert len(a.ui.state.prompt.points) == 1 and b.ui.state.prompt.is_empty
    assert a.ui.state.frame_index == 0 and b.ui.state.frame_index == 1
    b.page.wait_for_function("() => document.body.innerText.includes('frame 2/2')")
    a.studio.events.wait("masks", client_id=a.cid, timeout=120)
    assert a.ui.state.results and not b.ui.state.results
    b.shot("e2e_second_page")


def test_cka_job_from_the_ui_and_its_plot_draws(open_tab, studio, engine):
    assert "cka" in kind_names()
    tab = open_tab()
    ui = tab.ui
    tab.open_tab("Jobs")
    ui.jobs.cka_source.value = "natural"
    ui.jobs.cka_target.value = "transparent"
    ui.jobs.cka_images.value = 2
    ui.jobs.cka_seeds.value = 1
    after = studio.events.last_seq
    tab.page.get_by_text("Launch a CKA analysis").click()  # the folder starts collapsed
    tab.click_button("Compute CKA")
    sub = studio.events.wait("job_submitted", client_id=tab.cid, after=after, timeout=30)
    done = studio.events.wait("job_done", after=after, timeout=300, where=lambda e: e.data["id"] == sub.data["id"])
    assert done.data["state"] == "succeeded", engine.job_log(sub.data["id"], lines=30)
    drawn = studio.events.wait("cka_drawn", client_id=tab.cid, after=after, timeout=60)
    assert "natural" in drawn.data["report"] and "transparent" in drawn.data["report"]
    assert drawn.data["layers"] == 12  # sam-tiny's encoder blocks
    tab.open_tab("CKA")
    tab.page.wait_for_selector(".js-plotly-plot .main-svg", timeout=120_000)
    tab.page.wait_for_function("() => document.querySelectorAll('.js-plotly-plot .scatterlayer .trace').length >= 1")
    assert "trainable parameters" in tab.page.inner_text("body")
    tab.shot("e2e_cka")


def test_accept_and_export_writes_valid_coco(open_tab, studio):
    tab = open_tab()
    tab.wait_mounted()
    _, obj, after = _click_object(tab)
    studio.events.wait("masks", client_id=tab.cid, after=after, timeout=120)
    tab.open_tab("Compare")
    tab.click_button("Accept mask")
    studio.events.wait("accepted", client_id=tab.cid, after=after, timeout=30)
    tab.open_tab("Session")
    tab.click_button("Export COCO + PNG masks")
    ev = studio.events.wait("exported", client_id=tab.cid, after=after, timeout=60)
    coco = COCO(ev.data["coco"])
    anns = coco.loadAnns(coco.getAnnIds())
    assert anns and all(coco.annToMask(a).sum() == a["area"] > 0 for a in anns)
    tab.shot("e2e_session")


def test_finetune_on_an_annotation_session_becomes_a_model(open_tab, studio, engine):
    """Accept a mask, hand the session to the fine-tune form, train a tiny LoRA on it, compare it."""
    assert "finetune" in kind_names()
    tab = open_tab()
    ui = tab.ui
    tab.wait_mounted()
    _, _, after = _click_object(tab)
    studio.events.wait("masks", client_id=tab.cid, after=after, timeout=120)
    tab.open_tab("Compare")
    tab.click_button("Accept mask")
    studio.events.wait("accepted", client_id=tab.cid, after=after, timeout=30)
    tab.open_tab("Session")
    tab.click_button("Use as fine-tune dataset")
    ev = studio.events.wait("exported", client_id=tab.cid, after=after, timeout=60)
    before = {m.name for m in studio.models()}
    tab.open_tab("Jobs")
    tab.page.wait_for_function("() => document.body.innerText.includes('/annotations/default/export')")
    assert ui.jobs.dataset.value == ev.data["dir"]
    ui.jobs.method.value = "lora"
    ui.jobs.steps.value = 2
    ui.jobs.max_frames.value = 2
    after = studio.events.last_seq
    tab.click_button("Launch fine-tune")
    sub = studio.events.wait("job_submitted", client_id=tab.cid, after=after, timeout=30)
    assert sub.data["config"]["dataset"] == ev.data["dir"]
    done = studio.events.wait("job_done", after=after, timeout=400, where=lambda e: e.data["id"] == sub.data["id"])
    assert done.data["state"] == "succeeded", engine.job_log(sub.data["id"], lines=30)
    new = {m.name for m in studio.models()} - before
    assert new and set(new) <= set(ui.compare.checks)  # selectable in the Compare tab without a restart
    (name,) = new
    after = studio.events.last_seq
    ui.compare.select(name)  # ticking it re-runs the prompt with the new model too
    studio.events.wait("masks", client_id=tab.cid, after=after, timeout=120, where=lambda e: name in e.data["models"])
    assert name in ui.state.results
    tab.page.wait_for_function("() => document.body.innerText.includes('succeeded')")
    tab.shot("e2e_finetune")
