"""Generated datasets: deterministic, loadable through open_dataset in their layouts, demo set caching, CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from backend.data import open_dataset
from backend.data.synthetic import ALL_DOMAINS, GENERATOR_VERSION, ensure_demo, generate
from backend.data.synthetic.__main__ import main
from backend.data.synthetic.generate import render_unit
from backend.data.synthetic.writers import contiguous_splits
from backend.errors import ConfigError, CorruptFrameError, DatasetError

W, H = 128, 96


def _tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files_whatever_the_workers(tmp_path):
    a = generate("transparent", 3, tmp_path / "a", seed=4, width=W, height=H)
    b = generate("transparent", 3, tmp_path / "b", seed=4, width=W, height=H, workers=2)
    c = generate("transparent", 3, tmp_path / "c", seed=5, width=W, height=H)
    da, db, dc = _tree_digest(a), _tree_digest(b), _tree_digest(c)
    assert da == db
    assert da.keys() == dc.keys() and da != dc
    assert not list(tmp_path.glob(".*partial*"))  # temp folders are gone


def test_repsam_domains_load_with_ground_truth(tmp_path):
    root = generate("transparent", 3, tmp_path / "t", seed=0, width=W, height=H)
    ds = open_dataset(root)
    assert type(ds).__name__ == "RepsamDataset" and len(ds) == 3
    meta = json.loads((root / "metadata.json").read_text())
    assert meta["format"] == "repsam" and meta["generator_version"] == GENERATOR_VERSION
    assert meta["seed"] == 0 and meta["domain"] == "transparent" and meta["params"]["camera"] == "realsense_d415"
    rendered, _ = render_unit("transparent", 1, 1, seed=0, width=W, height=H)
    f = ds[1]
    assert np.array_equal(f.instances, rendered[0].instances)
    assert np.array_equal(f.semantic, rendered[0].semantic)
    assert np.allclose(f.depth, rendered[0].depth, atol=6e-4)  # mm quantisation
    assert np.array_equal(f.rgb, rendered[0].rgb)
    assert "depth_gt" in f.meta and f.meta["depth_gt"].shape == (H, W)
    assert f.meta["camera_pose"].shape == (4, 4) and f.intrinsics == rendered[0].intrinsics
    splits = json.loads((root / "splits.json").read_text())
    assert sorted(sum(splits.values(), [])) == ds.ids
    assert len(open_dataset(root, split="train")) == len(splits["train"])


def test_sequence_domain_splits_whole_sequences_in_blocks():
    sizes = [16] * 10
    s = contiguous_splits(sizes)
    assert s["train"] == list(range(0, 128)) and s["val"] == list(range(128, 144)) and s["test"] == list(range(144, 160))
    for name, idx in s.items():  # contiguous and made of whole sequences
        assert idx == list(range(idx[0], idx[-1] + 1)) and idx[0] % 16 == 0 and len(idx) % 16 == 0
    few = contiguous_splits([5])
    assert few["train"] == [0, 1, 2] and few["val"] == [3] and few["test"] == [4]


def test_sequence_frames_are_consecutive_views_of_one_scene(tmp_path):
    root = generate("sequence", 3, tmp_path / "s", seed=0, width=W, height=H)
    ds = open_dataset(root)
    frames = [ds[i] for i in range(3)]
    assert [f.meta["sequence"] for f in frames] == [0, 0, 0] and [f.meta["step"] for f in frames] == [0, 1, 2]
    assert frames[0].meta["objects"] == frames[2].meta["objects"]  # same scene
    moves = [np.linalg.norm(frames[i + 1].meta["camera_pose"][:3, 3] - frames[i].meta["camera_pose"][:3, 3])
             for i in range(2)]
    assert all(0.003 < m < 0.2 for m in moves)  # a smooth path, not independent views


def test_tabletop_writes_the_ocid_tree(tmp_path):
    root = generate("tabletop", 4, tmp_path / "ocid", seed=1, width=W, height=H)
    seqs = list(root.glob("ARID20/*/*/seq*"))
    assert len(seqs) == 1
    labels = sorted(seqs[0].glob("label/result_*.png"))
    assert len(labels) == 4 and len(list(seqs[0].glob("pcd/*.pcd"))) == 1
    rendered, info = render_unit("tabletop", 0, 4, seed=1, width=W, height=H)
    raw = cv2.imread(str(labels[-1]), cv2.IMREAD_UNCHANGED)
    bg = 2 if info["support"] == "table" else 1
    assert seqs[0].parts[-3] == ("table" if info["support"] == "table" else "floor")
    inst = rendered[-1].instances
    assert (raw[inst > 0] == inst[inst > 0] + bg).all() and (raw[inst == 0] <= bg).all()
    assert json.loads((root / "metadata.json").read_text())["format"] == "ocid"
    ds = open_dataset(root)
    assert type(ds).__name__ == "OCIDDataset" and len(ds) == 4
    f = ds[3]
    assert np.array_equal(f.instances, inst)
    assert f.intrinsics.fx == pytest.approx(rendered[-1].intrinsics.fx, rel=1e-3)  # fitted to our pcd
    # objects are added one per frame, OCID-style
    counts = [len(ds[i].instance_ids) for i in range(4)]
    assert counts == sorted(counts) and counts[-1] > counts[0]


def test_textureless_writes_a_bop_dataset_with_models_and_poses(tmp_path):
    root = generate("textureless", 2, tmp_path / "bop", seed=0, width=W, height=H)
    for name in ("camera.json", "models/models_info.json", "test/000001/scene_gt.json", "test/000001/scene_gt_info.json",
                 "test/000001/scene_camera.json", "test_targets_bop19.json"):
        assert (root / name).is_file(), name
    ds = open_dataset(root)
    assert type(ds).__name__ == "BOPDataset" and len(ds) == 2
    rendered, _ = render_unit("textureless", 0, 2, seed=0, width=W, height=H)
    f = ds[0]
    assert np.array_equal(f.instances, rendered[0].instances)
    gt = json.loads((root / "test/000001/scene_gt.json").read_text())["0"]
    k = f.intrinsics
    checked = 0
    for gt_id, g in enumerate(gt):
        mesh = trimesh.load(root / "models" / f"obj_{g['obj_id']:06d}.ply")
        assert mesh.extents.max() > 10  # millimetres
        R, t = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"])
        inner = trimesh.sample.volume_mesh(mesh, 300)  # interior points project strictly inside the silhouette
        pc = inner @ R.T + t  # mm, camera frame
        u = np.round(k.fx * pc[:, 0] / pc[:, 2] + k.cx).astype(int)
        v = np.round(k.fy * pc[:, 1] / pc[:, 2] + k.cy).astype(int)
        full = cv2.imread(str(root / f"test/000001/mask/000000_{gt_id:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        if ok.sum() > 10:
            assert full[v[ok], u[ok]].mean() > 0.9  # the posed model projects onto its mask
            checked += 1
    assert checked > 0
    # class of a BOP instance is its library obj_id; the uniform grey look of the parts
    obj = f.instances > 0
    assert obj.any() and (f.semantic[obj] >= 1).all()
    sat = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2HSV)[..., 1][obj]
    assert np.median(sat) < 40  # grey / white parts


@pytest.mark.parametrize("domain", ["clutter", "bin"])
def test_other_robotic_domains_load(tmp_path, domain):
    ds = open_dataset(generate(domain, 1, tmp_path / domain, seed=0, width=W, height=H))
    f = ds[0]
    assert len(ds) == 1 and f.instance_ids.size >= 3 and (f.depth > 0).mean() > 0.5


def test_natural_domain_uses_render_natural(tmp_path):
    root = generate("natural", 2, tmp_path / "n", seed=0, width=W, height=H)
    f = open_dataset(root)[1]
    assert (f.depth == 0).all() and f.instance_ids.size > 0 and f.rgb.shape == (H, W, 3)


def test_repsam_loader_reports_broken_files(tmp_path):
    root = generate("bin", 2, tmp_path / "b", seed=0, width=W, height=H)
    ds = open_dataset(root)
    (root / "frames/000001/depth.png").write_bytes(b"not a png")
    with pytest.raises(CorruptFrameError, match="depth.png"):
        ds[1]
    cv2.imwrite(str(root / "frames/000000/instances.png"), np.zeros((10, 10), np.uint16))
    with pytest.raises(CorruptFrameError, match="instances.png"):
        ds[0]
    assert list(ds.iter_frames()) == [] and len(ds.skipped) == 2
    (root / "splits.json").unlink()
    with pytest.raises(DatasetError, match="splits.json"):
        len(open_dataset(root, split="val"))
    meta = json.loads((root / "metadata.json").read_text())
    (root / "metadata.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(DatasetError, match="format_version"):
        open_dataset(root, fmt="repsam")


def test_generate_refuses_bad_arguments_and_foreign_folders(tmp_path):
    with pytest.raises(ConfigError, match="domain"):
        generate("underwater", 2, tmp_path / "x", seed=0)
    with pytest.raises(ConfigError, match="n must"):
        generate("bin", 0, tmp_path / "x", seed=0)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(DatasetError, match="not empty"):
        generate("bin", 1, foreign, seed=0, width=W, height=H)
    with pytest.raises(DatasetError, match="refusing"):
        generate("bin", 1, foreign, seed=0, width=W, height=H, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_ensure_demo_builds_every_domain_once(tmp_path):
    root = ensure_demo(tmp_path / "demo", frames=1, width=64, height=48)
    assert sorted(p.name for p in root.iterdir()) == sorted(ALL_DOMAINS)
    stamps = {d: (root / d / "metadata.json").stat().st_mtime_ns for d in ALL_DOMAINS}
    for d in ALL_DOMAINS:
        assert len(open_dataset(root / d)) == 1
    meta = json.loads((root / "bin" / "metadata.json").read_text())
    (root / "bin" / "metadata.json").write_text(json.dumps({**meta, "generator_version": "0.0.1"}))  # stale
    ensure_demo(root, frames=1, width=64, height=48)
    after = {d: (root / d / "metadata.json").stat().st_mtime_ns for d in ALL_DOMAINS}
    assert after["bin"] != stamps["bin"]
    assert all(after[d] == stamps[d] for d in ALL_DOMAINS if d != "bin")  # complete ones are reused


def test_cli_writes_a_dataset(tmp_path, capsys):
    assert main(["--domain", "clutter", "--n", "1", "--out", str(tmp_path / "c"), "--width", "64", "--height", "48"]) == 0
    assert len(open_dataset(tmp_path / "c")) == 1
    assert main(["--domain", "clutter", "--n", "1", "--out", str(tmp_path / "c"), "--width", "64", "--height", "48"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_split_shares_of_the_repsam_layout(tmp_path):
    root = generate("bin", 10, tmp_path / "b", seed=0, width=W, height=H, splits=(0.5, 0.2, 0.3))
    splits = json.loads((root / "splits.json").read_text())
    sizes = {k: len(v) for k, v in splits.items()}
    assert sizes["train"] > sizes["test"] >= sizes["val"] >= 1 and sum(sizes.values()) == 10
    assert len(open_dataset(root, split="test")) == sizes["test"]
    assert json.loads((root / "metadata.json").read_text())["splits"] == [0.5, 0.2, 0.3]
    with pytest.raises(DatasetError, match="sum"):
        generate("bin", 2, tmp_path / "c", seed=0, width=W, height=H, splits=(0.5, 0.5, 0.5))
    with pytest.raises(DatasetError, match="repsam layout"):
        generate("tabletop", 2, tmp_path / "d", seed=0, width=W, height=H, splits=(0.5, 0.2, 0.3))
