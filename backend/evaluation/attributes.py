"""What an object instance is, from its frame alone (pure: arrays in, a dict out).

Every attribute is one a robotics user asks about when SAM fails: how big the object is in the image, how much
of it has valid depth (transparent and dark objects lose it), how far it is, whether it touches the image border,
how occluded it is and what it is made of, where the dataset says so (the synthetic domains record each object's
material, family and class; BOP datasets record the visible fraction).
"""

from __future__ import annotations

from typing import Any


from backend.data.frame import RGBDFrame

__all__ = ["instance_attributes", "object_info"]


def object_info(frame: RGBDFrame, instance_id: int) -> dict[str, Any]:
    """The dataset's own description of one instance (material, family, class, visible fraction), where known."""
    out: dict[str, Any] = {}
    for obj in frame.meta.get("objects") or ():
        if isinstance(obj, dict) and int(obj.get("instance_id", -1)) == int(instance_id):
            for key in ("material", "family", "class_id", "class_name", "model_id"):
                if obj.get(key) is not None:
                    out[key] = obj[key]
            for key in ("visib_fract", "visible_fraction"):
                if obj.get(key) is not None:
                    out["occlusion"] = round(1.0 - float(obj[key]), 4)
    visib = frame.meta.get("visib_fract")
    if isinstance(visib, dict) and str(instance_id) in visib:
        out["occlusion"] = round(1.0 - float(visib[str(instance_id)]), 4)
    return out


def instance_attributes(frame: RGBDFrame, instance_id: int) -> dict[str, Any]:
    """Attributes of instance `instance_id` of `frame`.

    Returns:
        area_px (int, pixels), depth_valid (fraction 0..1 of its pixels with depth > 0), mean_depth_m (metres,
        over its valid pixels; None without any), touches_border (bool: a pixel on the outermost row/column),
        and `object_info`'s material / family / class_id / occlusion where the dataset records them.
    """
    mask = frame.instances == instance_id
    area = int(mask.sum())
    depth = frame.depth[mask]
    valid = depth > 0
    border = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    out: dict[str, Any] = {"area_px": area, "depth_valid": round(float(valid.mean()) if area else 0.0, 4),
                           "mean_depth_m": round(float(depth[valid].mean()), 4) if valid.any() else None,
                           "touches_border": border}
    out.update(object_info(frame, instance_id))
    return out
