"""The studio without a browser: a real viser server and engine, clients over the real websocket."""

from __future__ import annotations

import numpy as np
import pytest
from pycocotools.coco import COCO

from backend.api import open_dataset
from repsam_ui.scene_panel import CAMERA_WXYZ
from repsam_ui.state import ModelResult
from tests.helpers import object_point as _object_point
from tests.helpers import wait_until
from tests.helpers import world as _world


def test_tab_loads_the_first_dataset_and_keeps_full_resolution(studio, connect):
    b, ui = connect()
    st = ui.state
    assert st.dataset == "tabletop" and st.frame_index == 0 and st.n_frames == 2
    valid = int((st.frame.depth > 0).sum())
    assert st.cloud.n == valid  # every valid pixel kept for picking
    assert len(st.cloud.display) == min(valid, 5000)  # the browser gets the capped subset
    assert ui.viewport.points_handle.points.shape == (len(st.cloud.display), 3)
    assert [d.name for d in studio.datasets()] == ["tabletop", "transparent"]
    assert all(p is not None for p in (ui.scene, ui.cka, ui.compare, ui.jobs, ui.session))  # every tab got its panel


def test_scene_click_over_the_socket_adds_the_clicked_pixel(studio, connect):
    b, ui = connect()
    i, (u, v) = _object_point(ui)
    after = studio.events.last_seq
    b.click_scene((0, 0, 0), _world(ui.state.cloud.points[i]))  # from the depth camera's centre
    ev = studio.events.wait("click", client_id=ui.client.client_id, after=after)
    assert abs(ev.data["x"] - u) <= 1 and abs(ev.data["y"] - v) <= 1 and ev.data["positive"]
    b.click_scene((0, 0, 0), _world(ui.state.cloud.points[i]), modifier="alt")
    ev = studio.events.wait("click", client_id=ui.client.client_id, after=ev.seq)
    assert not ev.data["positive"]
    assert ui.state.prompt.labels == [1, 0]
    b.set_value(ui.scene.undo_btn, True)
    ev = studio.events.wait("prompt", client_id=ui.client.client_id, after=ev.seq)
    assert ev.data["labels"] == [1] and ui.state.prompt.labels == [1]


def test_scene_click_into_empty_space_says_so_and_adds_nothing(studio, connect):
    b, ui = connect()
    after = studio.events.last_seq
    b.click_scene((0, 0, 0), _world((0.0, 0.0, -1.0)))  # straight away from the scene
    ev = studio.events.wait("scene_click", client_id=ui.client.client_id, after=after)
    assert ev.data["hit"] == "none"
    assert "No point under that click" in ui.scene.prompt_info.content
    assert ui.state.prompt.points == [] and not studio.events.events("click", client_id=ui.client.client_id,
                                                                     after=after)


def test_image_click_maps_to_pixels(studio, connect):
    b, ui = connect()
    wxyz, pos, rw, rh = ui.viewport.image_pose
    h, w = ui.state.frame.rgb.shape[:2]
    u, v = 37, 81
    local = np.array([((u + 0.5) / w - 0.5) * rw, ((v + 0.5) / h - 0.5) * rh, 0.0])
    target = _world(np.asarray(pos) + local)
    eye = _world([pos[0], pos[1], pos[2] - 1.0])
    after = studio.events.last_seq
    b.click_node("/rgbd_cam/image", ui.client.scene._owner_id, eye, target - eye)
    b.click_scene(eye, target - eye)  # the browser also reports the scene-level click; it must not add twice
    ev = studio.events.wait("click", client_id=ui.client.client_id, after=after)
    assert abs(ev.data["x"] - u) < 0.6 and abs(ev.data["y"] - v) < 0.6
    with pytest.raises(TimeoutError):  # the scene-level report of the same click adds nothing
        studio.events.wait("click", client_id=ui.client.client_id, after=ev.seq, timeout=1.0)
    assert len(ui.state.prompt.points) == 1


def test_shift_drag_box_from_the_viewer_camera(studio, connect):
    b, ui = connect()
    K = ui.state.frame.intrinsics
    fov = 2 * np.arctan(K.height / (2 * K.fy))
    b.set_camera(CAMERA_WXYZ, (0, 0, 0), fov=fov, width=K.width, height=K.height)
    after = studio.events.last_seq
    wait_until(lambda: ui.client.camera.fov == fov, timeout=10, interval=0.02, what="the viewer camera")
    b.rect_select((40 / K.width, 30 / K.height), (100 / K.width, 90 / K.height))
    ev = studio.events.wait("box", client_id=ui.client.client_id, after=after)
    x1, y1, x2, y2 = ev.data["box"]
    assert abs(x1 - 40) <= 2 and abs(y1 - 30) <= 2 and abs(x2 - 100) <= 2 and abs(y2 - 90) <= 2
    assert ui.state.prompt.box == ev.data["box"]


def test_gui_inputs_over_the_socket(studio, connect):
    b, ui = connect()
    rgb = ui.viewport.points_handle.colors.copy()
    after = studio.events.last_seq
    b.set_value(ui.scene.color, "Depth")
    studio.events.wait("colors", client_id=ui.client.client_id, after=after, where=lambda e: e.data["mode"] == "Depth")
    assert not np.array_equal(ui.viewport.points_handle.colors, rgb)
    b.set_value(ui.scene.frame, 1)
    ev = studio.events.wait("cloud_sent", client_id=ui.client.client_id, after=after)
    assert ev.data["index"] == 1 and ui.state.frame_index == 1
    b.set_value(ui.scene.dataset, "transparent")
    ev = studio.events.wait("cloud_sent", client_id=ui.client.client_id, after=ev.seq)
    assert ev.data["dataset"] == "transparent" and ui.state.frame.meta.get("domain") == "transparent"


def test_bad_path_is_a_notification_that_says_what_to_do(studio, connect):
    b, ui = connect()
    after = studio.events.last_seq
    ui.scene.path.value = "../../../etc"
    b.set_value(ui.scene.open_btn, True)
    ev = studio.events.wait("error", client_id=ui.client.client_id, after=after)
    assert ev.data["type"] == "PathOutsideRootError" and "--data-root" in ev.data["message"]
    ui.scene.path.value = "tabletop/nothing-here"
    b.set_value(ui.scene.open_btn, True)
    ev = studio.events.wait("error", client_id=ui.client.client_id, after=ev.seq)
    assert ev.data["type"] == "DatasetError"
    assert ui.state.dataset == "tabletop"  # the tab still shows its frame


def test_two_tabs_keep_their_own_state(studio, connect):
    b1, ui1 = connect()
    b2, ui2 = connect()
    assert ui1 is not ui2 and ui1.state is not ui2.state
    i, _ = _object_point(ui1)
    after = studio.events.last_seq
    b1.click_scene((0, 0, 0), _world(ui1.state.cloud.points[i]))
    studio.events.wait("click", client_id=ui1.client.client_id, after=after)
    b2.set_value(ui2.scene.frame, 1)
    studio.events.wait("cloud_sent", client_id=ui2.client.client_id, after=after)
    assert len(ui1.state.prompt.points) == 1 and ui2.state.prompt.is_empty
    assert ui1.state.frame_index == 0 and ui2.state.frame_index == 1


def test_accept_autosaves_and_export_writes_valid_coco(studio, connect, engine):
    b, ui = connect()
    st = ui.state
    gt = st.frame.instances == int(st.frame.instances.max())
    r = ModelResult("sam-tiny", "SAM tiny", gt, 0.9, {"iou": 1.0, "boundary_f1": 1.0, "instance_id": 1}, {}, 5.0)
    after = studio.events.last_seq
    ui.session.accept(r, label="mug", prompt={"points": [[1, 2]], "labels": [1], "box": None})
    studio.events.wait("accepted", client_id=ui.client.client_id, after=after)
    saved = engine.config.workspace / "annotations" / "default" / "session.json"
    assert saved.is_file()
    b.set_value(ui.session.export_btn, True)
    ev = studio.events.wait("exported", client_id=ui.client.client_id, after=after)
    coco = COCO(ev.data["coco"])
    (ann,) = coco.loadAnns(coco.getAnnIds())
    assert coco.loadCats(ann["category_id"])[0]["name"] == "mug"
    assert np.array_equal(coco.annToMask(ann).astype(bool), gt)
    assert open_dataset(ev.data["dir"]).fmt == "repsam"  # a fine-tune can train on the export


def test_jobs_panel_follows_a_real_job(studio, connect, engine):
    b, ui = connect()
    engine.start_worker()
    after = studio.events.last_seq
    jid = engine.submit_job("sleep", {"seconds": 0.6, "steps": 4})
    studio.launched(jid, ui.client.client_id)
    ev = studio.events.wait("job_done", after=after, timeout=60, where=lambda e: e.data["id"] == jid)
    assert ev.data["state"] == "succeeded"
    row = ui.jobs._rows[jid]
    assert row["bar"].value == 100.0 and "succeeded" in row["text"].content and not row["cancel"].visible
    assert ui.jobs._watched == jid and len(ui.jobs.curve.data[0]) >= 2  # the live loss curve got points


def test_cancel_from_the_job_row_and_failed_jobs_notify(studio, connect, engine):
    b, ui = connect()
    engine.start_worker()
    after = studio.events.last_seq
    long = engine.submit_job("sleep", {"seconds": 60, "steps": 60})
    studio.launched(long, ui.client.client_id)
    studio.watcher.poll()  # the row appears on the poll after submission
    b.set_value(ui.jobs._rows[long]["cancel"], True)
    ev = studio.events.wait("job_done", after=after, timeout=60, where=lambda e: e.data["id"] == long)
    assert ev.data["state"] == "cancelled"
    bad = engine.submit_job("sleep", {"seconds": 0.2, "steps": 2, "fail_at_step": 1})
    studio.launched(bad, ui.client.client_id)
    ev = studio.events.wait("job_done", after=after, timeout=60, where=lambda e: e.data["id"] == bad)
    assert ev.data["state"] == "failed"
    assert "failed" in ui.jobs._rows[bad]["text"].content  # the tabs were updated before the studio's event


def test_two_tabs_on_one_session_keep_both_annotations(studio, connect, engine):
    from backend.sessions import AnnotationSession

    b1, ui1 = connect()
    b2, ui2 = connect()
    assert ui1.session.session is ui2.session.session  # the session is shared on purpose
    for ui, label in ((ui1, "cup"), (ui2, "bowl")):
        st = ui.state
        gt = st.frame.instances == int(st.frame.instances.max())
        after = studio.events.last_seq
        ui.session.accept(ModelResult("sam-tiny", "sam-tiny", gt, 0.5, None, {}, 1.0), label=label, prompt=None)
        studio.events.wait("accepted", client_id=ui.client.client_id, after=after)
    back = AnnotationSession.load(engine.config.workspace / "annotations", "default")
    assert sorted(a.label for a in back.annotations) == ["bowl", "cup"]
    assert len({a.id for a in back.annotations}) == 2
    ui2.session.name.value = "other"
    after = studio.events.last_seq
    b2.set_value(ui2.session.open_btn, True)
    ev = studio.events.wait("session_opened", client_id=ui2.client.client_id, after=after)
    assert ev.data == {"name": "other", "annotations": 0}
    assert ui2.session.session.name == "other" and len(ui2.session.session) == 0
    assert ui1.session.session.name == "default" and len(ui1.session.session) == 2


def test_click_segments_with_every_selected_model_and_clear_removes_the_masks(studio, connect):
    b, ui = connect()
    i, (u, v) = _object_point(ui)
    after = studio.events.last_seq
    b.click_scene((0, 0, 0), _world(ui.state.cloud.points[i]))
    ev = studio.events.wait("masks", client_id=ui.client.client_id, after=after, timeout=120)
    assert ev.data["models"] == ui.state.selected_models and ui.state.results
    r = next(iter(ui.state.results.values()))
    h, w = ui.state.frame.rgb.shape[:2]
    assert r.mask.shape == (h, w) and r.metrics is not None and 0 <= r.metrics["iou"] <= 1
    assert "IoU" in ui.compare.table.content and ui.compare.accept_from.value == r.name
    b.set_value(ui.scene.color, "Model mask")
    studio.events.wait("colors", client_id=ui.client.client_id, after=ev.seq, where=lambda e: e.data["mode"] == "Model mask")
    after = studio.events.last_seq
    b.set_value(ui.scene.clear_btn, True)
    studio.events.wait("prompt", client_id=ui.client.client_id, after=after)
    studio.events.wait("colors", client_id=ui.client.client_id, after=after)
    assert ui.state.results == {} and ui.compare.table.content == ""
    assert np.array_equal(ui.viewport.points_handle.colors, ui.state.cloud.colors[ui.state.cloud.display])


def test_edge_aware_masks_can_be_switched_off_in_the_compare_tab(studio, connect):
    b, ui = connect()
    i, _ = _object_point(ui)
    after = studio.events.last_seq
    b.click_scene((0, 0, 0), _world(ui.state.cloud.points[i]))
    ev = studio.events.wait("masks", client_id=ui.client.client_id, after=after, timeout=120)
    assert ui.compare.refine.value is True and "edge-aware (colour-guided filter)" in ui.compare.table.content
    refined = {n: r.mask.copy() for n, r in ui.state.results.items()}
    b.set_value(ui.compare.refine, False)  # unticking re-runs the prompt with SAM's bilinear upscale
    studio.events.wait("masks", client_id=ui.client.client_id, after=ev.seq, timeout=120)
    plain = {n: r.mask for n, r in ui.state.results.items()}
    assert plain.keys() == refined.keys() and "bilinear upscale" in ui.compare.table.content
    # the studio's models all run on sam-tiny, whose masks the filter refines: the masks change
    assert any(not np.array_equal(plain[n], refined[n]) for n in plain)
