"""The target-vs-target floor: domain CKA between two scene-disjoint halves of one target set, per block.

A robot dataset has few scenes and many frames of each, so its frames are not independent samples. The source floor
(two halves of the natural set) says how low domain CKA falls by sampling alone for independent images; the target
floor says the same for the target's own scenes. A target floor well below the source floor shows within-domain
correlation: a "shift" of that size could come from which scenes were drawn. It is a diagnostic beside the report
(no rank rule reads it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from backend.analysis.images import draw_group_halves, scene_of
from backend.analysis.layer_shift import AnalysisConfig, domain_layer_similarity
from backend.analysis.report import DEFINITIONS

__all__ = ["target_floor"]


def target_floor(model: Any, frames: Sequence, *, n_images: int = 16, seeds: Sequence[int] = (42, 123, 456, 789, 1024),
                 batch_size: int = 4) -> dict[str, Any]:
    """Domain CKA of the frozen `model` between two scene-disjoint halves of `frames`, per block, over seeds.

    Args:
        frames: the target's frames (`.rgb` uint8[H, W, 3], `.meta` naming the scene: see `images.scene_of`).
        n_images: frames per half and seed (fewer when a half holds fewer); seeds: each splits the scenes anew.

    Returns:
        JSON-ready {"rho": {block: mean over seeds}, "std": {block: std over seeds (0 for one seed)}, "per_seed":
        [[rho per block]], "n_images", "n_scenes", "n_frames", "seeds", "definition", "note"}.
    """
    groups = [scene_of(f) for f in frames]
    per_seed, n_used = [], []
    for s in seeds:
        ia, ib = draw_group_halves(groups, n_images, int(s))
        rep = domain_layer_similarity(model, [frames[i] for i in ia], [frames[i] for i in ib], config=AnalysisConfig(
            n_images=len(ia), seeds=(int(s),), floor=False, batch_size=batch_size))
        sim = rep.similarity()
        per_seed.append([float(sim[k]) for k in sorted(sim)])
        n_used.append(len(ia))
    arr = np.asarray(per_seed)
    std = arr.std(axis=0, ddof=1) if len(seeds) > 1 else np.zeros(arr.shape[1])
    return {"rho": {int(k): float(v) for k, v in enumerate(arr.mean(axis=0))},
            "std": {int(k): float(v) for k, v in enumerate(std)}, "per_seed": per_seed,
            "n_images": min(n_used), "n_scenes": len(set(groups)), "n_frames": len(frames),
            "seeds": [int(s) for s in seeds], "definition": DEFINITIONS["domain"],
            "note": "seeds split the scenes anew and may share frames: a diagnostic, not an independent test"}
