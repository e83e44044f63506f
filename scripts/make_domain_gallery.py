"""Render one picture per synthetic domain (RGB | depth colormap | instances) into docs/images/domains/<domain>.png.

    python scripts/make_domain_gallery.py [--out docs/images/domains] [--seed 1] [--domains tabletop bin ...]

Each picture is three 320x240 tiles of a 640x480 frame rendered exactly as `generate()` renders it (same
seed -> same frame as frame 0 of a generated dataset; for `tabletop` the last, fullest frame of the first
sequence). Depth: turbo colormap over the frame's valid range, black = missing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.data.frame import RGBDFrame  # noqa: E402
from backend.data.synthetic.domains import ALL_DOMAINS, domain_config  # noqa: E402
from backend.data.synthetic.generate import render_unit  # noqa: E402
from backend.data.synthetic.writers import write_bytes  # noqa: E402

TILE = (320, 240)


def depth_tile(depth: np.ndarray) -> np.ndarray:
    """Turbo colormap of depth (metres) over its 2nd-98th percentile, missing pixels black; RGB uint8."""
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), np.uint8)
    lo, hi = np.percentile(depth[valid], [1, 98])
    hi = min(hi, lo + 2.0 * (np.median(depth[valid]) - lo) + 0.05)  # keep the workspace's contrast
    t = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    col = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1].copy()
    col[~valid] = 0
    return col


def instance_tile(frame: RGBDFrame) -> np.ndarray:
    """Instances in distinct colours over a dimmed greyscale of the RGB; RGB uint8."""
    grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    out = np.repeat((grey * 0.35).astype(np.uint8)[:, :, None], 3, axis=2)
    for i in frame.instance_ids:
        hue = (i * 0.61803398875) % 1.0
        rgb = cv2.cvtColor(np.uint8([[[int(hue * 179), 200, 255]]]), cv2.COLOR_HSV2RGB)[0, 0]
        out[frame.instances == i] = rgb
    edges = cv2.morphologyEx(frame.instances.astype(np.uint16), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    out[edges] = 255
    return out


def gallery_image(frame: RGBDFrame) -> np.ndarray:
    tiles = [frame.rgb, depth_tile(frame.depth), instance_tile(frame)]
    small = [cv2.resize(t, TILE, interpolation=cv2.INTER_AREA) for t in tiles]
    gap = np.full((TILE[1], 4, 3), 255, np.uint8)
    return np.concatenate([small[0], gap, small[1], gap, small[2]], axis=1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("docs/images/domains"))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--domains", nargs="*", default=list(ALL_DOMAINS))
    args = p.parse_args(argv)
    for d in args.domains:
        count = domain_config(d).frames_per_scene if d == "tabletop" else 1
        frames, _ = render_unit(d, 0, count, seed=args.seed)
        img = gallery_image(frames[-1])
        ok, buf = cv2.imencode(".png", img[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
        assert ok
        path = args.out / f"{d}.png"
        write_bytes(path, buf.tobytes())
        print(f"{path}  {len(buf) / 1024:.0f} KB  instances={len(frames[-1].instance_ids)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
