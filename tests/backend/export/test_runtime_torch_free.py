"""The exported folder's runtime runs where torch cannot be imported, from its own runtime/ copy alone, and gives
the in-process runtime's masks; misuse is refused with the project's errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from backend.errors import ExportError, ModelError, PromptError
from backend.export.exporter import RUNTIME_FILES, export_model
from backend.export.runtime import OnnxPredictor

BLOCK_TORCH = """
import importlib.abc, sys
class _NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "transformers", "peft"):
            raise ImportError(f"{name} is blocked: the runtime must not import it")
sys.meta_path.insert(0, _NoTorch())
"""

RUN = BLOCK_TORCH + """
import json, sys
import numpy as np
from backend.export.runtime import OnnxPredictor
d = np.load(sys.argv[2])
p = OnnxPredictor(sys.argv[1], threads=1)
p.set_image(d["rgb"], depth=d["depth"])
pred = p.predict(points=d["points"], labels=d["labels"], box=d["box"])
refined = p.predict(points=d["points"], labels=d["labels"], mask_input=pred.low_res_logits[pred.best], multimask=False)
np.savez(sys.argv[3], masks=pred.masks, scores=pred.scores, refined=refined.masks)
print(json.dumps({"torch_loaded": "torch" in sys.modules, "backend": __import__("backend").__file__}))
"""


@pytest.mark.slow  # one encoder export (shared with test_parity through the session fixture)
def test_the_runtime_runs_without_torch_from_the_exported_folder(exports, demo_frames, tmp_path):
    out = exports("repsam")  # the depth-fusion run: the encoder graph takes depth too
    assert sorted(str(p.relative_to(out / "runtime")) for p in (out / "runtime").rglob("*.py")) == sorted(RUNTIME_FILES)
    f = demo_frames[0]
    ys, xs = np.nonzero(f.instances == np.unique(f.instances)[1])
    pts, labels = np.array([[xs.mean(), ys.mean()]]), np.array([1])
    box = np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float64)
    np.savez(tmp_path / "in.npz", rgb=f.rgb, depth=f.depth, points=pts, labels=labels, box=box)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(out / "runtime")}
    r = subprocess.run([sys.executable, "-c", RUN, str(out), str(tmp_path / "in.npz"), str(tmp_path / "res.npz")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["torch_loaded"] is False and info["backend"].startswith(str(out / "runtime"))
    got = np.load(tmp_path / "res.npz")
    here = OnnxPredictor(out, threads=1)
    here.set_image(f)
    pred = here.predict(points=pts, labels=labels, box=box)
    np.testing.assert_array_equal(got["masks"], pred.masks)
    assert got["masks"].shape == (3, *f.rgb.shape[:2]) and got["refined"].shape == (1, *f.rgb.shape[:2])


@pytest.mark.slow
def test_runtime_misuse_is_refused(exports, demo_frames, tmp_path):
    p = OnnxPredictor(exports("repsam"), threads=1)
    with pytest.raises(ModelError, match="set_image"):
        p.predict(points=[[1, 1]], labels=[1])
    with pytest.raises(ModelError, match="depth"):
        p.set_image(demo_frames[0].rgb)
    p.set_image(demo_frames[0])
    with pytest.raises(PromptError, match="empty"):
        p.predict()
    with pytest.raises(PromptError, match="outside"):
        p.predict(points=[[5000, 1]], labels=[1])
    with pytest.raises(PromptError, match="labels"):
        p.predict(points=[[1, 1], [2, 2]], labels=[1])
    with pytest.raises(PromptError, match="mask_input"):
        p.predict(points=[[1, 1]], labels=[1], mask_input=np.zeros((7, 7)))
    with pytest.raises(ExportError, match="not an export folder"):
        OnnxPredictor(tmp_path)


def test_what_cannot_be_exported_is_refused_naming_the_part(tmp_path):
    run = tmp_path / "runs" / "bottleneck"
    (run / "adapter").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"model": "sam-tiny", "weights": "embedded", "base_seed": 0,
                                                 "adapter": {"method": "bottleneck-adapter"}, "depth": {}}))
    with pytest.raises(ExportError, match="image encoder.*bottleneck-adapter.*not a PEFT adapter"):
        export_model(run, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep")
    with pytest.raises(ExportError, match="not empty"):
        export_model("sam-tiny", tmp_path / "full")
    assert (tmp_path / "full" / "x").read_text() == "keep"
