"""Make the README GIFs of the grasping evaluation: a few oracle trials per scenario, filmed with pybullet's CPU
TinyRenderer (the Panda and the objects in their material colours), one GIF per scenario, each under 2 MB.

    .venv/bin/python scripts/make_grasp_gif.py --scenarios standard,transparent,clutter,bin --trials 2

Writes docs/images/grasping/<scenario>.gif. The inset in the top-left corner is the RGB view the model gets
(the project's renderer, with the scenario's sensor), with the mask outlined.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.grasping.config import SCENARIOS, TrialConfig  # noqa: E402
from backend.grasping.segmenters import make_segmenter  # noqa: E402
from backend.grasping.trial import prepare_trial, run_trial  # noqa: E402

OUT = ROOT / "docs" / "images" / "grasping"
MAX_BYTES = 2_000_000


class Recorder:
    """Films the world every `every` physics steps from a fixed viewpoint around the workspace."""

    def __init__(self, target: np.ndarray, *, size=(320, 240), every: int = 24, inset: np.ndarray | None = None):
        self.size, self.every, self.frames = size, every, []
        self.target, self.inset = target, inset
        self._n = 0

    def attach(self, world, robot) -> None:
        self.world = world
        world.add_step_callback(self)

    def __call__(self) -> None:
        self._n += 1
        if self._n % self.every:
            return
        c = self.world.client
        w, h = self.size
        view = c.computeViewMatrixFromYawPitchRoll(list(map(float, self.target)), 0.95, 40.0, -30.0, 0.0, 2)
        proj = c.computeProjectionMatrixFOV(50.0, w / h, 0.05, 5.0)
        img = c.getCameraImage(w, h, view, proj, renderer=pb.ER_TINY_RENDERER)[2]
        rgb = np.asarray(img, np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        if self.inset is not None:
            ih, iw = self.inset.shape[:2]
            rgb[2:2 + ih, 2:2 + iw] = self.inset
        self.frames.append(rgb)


def _inset(frame, mask, width: int = 80) -> np.ndarray:
    from scipy import ndimage

    rgb = frame.rgb.copy()
    edge = mask & ~ndimage.binary_erosion(mask, iterations=2)
    rgb[edge] = (40, 255, 40)
    im = Image.fromarray(rgb).resize((width, int(width * frame.height / frame.width)), Image.BILINEAR)
    return np.asarray(im)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--model", default="oracle")
    args = ap.parse_args()
    cfg = TrialConfig(robot="panda", image_width=320, image_height=240, hold_s=1.0)
    seg = make_segmenter(args.model)
    OUT.mkdir(parents=True, exist_ok=True)
    for sc in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        frames = []
        for t in range(args.trials):
            prep = prepare_trial(sc, args.seed, t, cfg)
            if prep.target == 0:
                continue
            gt = prep.frame.instances == prep.target
            mask = np.asarray(seg(prep.frame, _point(gt)), bool)
            rec = Recorder(prep.scene.target, inset=_inset(prep.frame, mask))
            r = run_trial(prep, seg, model=args.model, on_world=rec.attach, visual=True)
            print(f"{sc} trial {t}: {'success' if r.success else r.failure} ({len(rec.frames)} frames)")
            frames += rec.frames + [rec.frames[-1]] * 6 if rec.frames else []
        if not frames:
            continue
        path = OUT / f"{sc}.gif"
        step = 1
        while True:
            ims = [Image.fromarray(f).quantize(colors=96, method=Image.Quantize.MEDIANCUT) for f in frames[::step]]
            ims[0].save(path, save_all=True, append_images=ims[1:], duration=80 * step, loop=0, optimize=True)
            if path.stat().st_size < MAX_BYTES or step >= 8:
                break
            step += 1
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {len(ims)} frames)")


def _point(gt):
    from backend.grasping.segmenters import interior_point

    return interior_point(gt)


if __name__ == "__main__":
    main()
