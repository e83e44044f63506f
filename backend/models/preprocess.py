"""SAM's image and coordinate transforms (pure torch/numpy): resize-longest-side, normalise, pad, and back; or
SAM 2's square resize (no padding: `square=True`).

Coordinates are pixels (x, y) with (0, 0) the centre of the top-left pixel, in the original image unless named
`*_input` (the resized, padded model input of side `image_size`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["PIXEL_MEAN", "PIXEL_STD", "InputGeometry", "geometry", "prepare_image", "prepare_depth", "to_input_coords",
           "to_input_boxes", "upscale_logits"]

PIXEL_MEAN = (123.675, 116.28, 103.53)  # SAM's RGB normalisation, 0..255 scale
PIXEL_STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class InputGeometry:
    """How an original H x W image maps onto the square model input.

    Args:
        orig_hw: original (height, width) in pixels.
        resized_hw: (height, width) after resizing the longest side to `image_size`.
        image_size: side of the padded square input.
        square: the image was resized to image_size x image_size (SAM 2), not longest side + pad (SAM): masks then
            come back with one resize from the low-res logits, as SAM 2 does.
    """

    orig_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    image_size: int
    square: bool = False

    @property
    def scale(self) -> float:
        return self.resized_hw[0] / self.orig_hw[0] if self.orig_hw[0] >= self.orig_hw[1] else \
            self.resized_hw[1] / self.orig_hw[1]


def geometry(orig_hw: tuple[int, int], image_size: int, *, square: bool = False) -> InputGeometry:
    """The resize-longest-side geometry for an image of (height, width) `orig_hw` (`square`: SAM 2's square resize)."""
    h, w = orig_hw
    if square:
        return InputGeometry((h, w), (image_size, image_size), image_size, square=True)
    s = image_size / max(h, w)
    return InputGeometry((h, w), (int(round(h * s)), int(round(w * s))), image_size)


def prepare_image(rgb: np.ndarray | torch.Tensor, image_size: int, *,
                  square: bool = False) -> tuple[torch.Tensor, InputGeometry]:
    """Resize the longest side to `image_size`, normalise with SAM's mean/std, pad bottom/right with zeros.

    Args:
        rgb: uint8[H, W, 3] RGB (numpy) or float[3, H, W] 0..255 (torch).
        image_size: model input side in pixels.
        square: resize both sides to `image_size` instead (SAM 2; no padding). SAM 2 normalises with ImageNet's
            mean/std, which are SAM's divided by 255, so the normalised pixels are the same.

    Returns:
        float32[3, image_size, image_size] tensor, and the geometry to map coordinates and masks.
    """
    if isinstance(rgb, np.ndarray):
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"expected an HxWx3 RGB image, got shape {rgb.shape}")
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float()
    else:
        x = rgb.float()
    geo = geometry((int(x.shape[1]), int(x.shape[2])), image_size, square=square)
    if geo.resized_hw != geo.orig_hw:
        x = F.interpolate(x[None], size=geo.resized_hw, mode="bilinear", align_corners=False, antialias=True)[0]
    mean = torch.tensor(PIXEL_MEAN).view(3, 1, 1)
    std = torch.tensor(PIXEL_STD).view(3, 1, 1)
    x = (x - mean) / std
    out = torch.zeros(3, image_size, image_size)
    out[:, : geo.resized_hw[0], : geo.resized_hw[1]] = x
    return out, geo


def prepare_depth(depth: np.ndarray, image_size: int) -> torch.Tensor:
    """Depth in the model-input geometry, aligned with the image embedding.

    Args:
        depth: float[H, W] metres, 0 = missing.
        image_size: model input side in pixels.

    Returns:
        float32[1, 1, image_size, image_size]: longest side resized to `image_size` (nearest, so holes stay 0 and
        no depth is invented across edges), padded bottom/right with 0 (missing), like `prepare_image`.
    """
    d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None, None]
    geo = geometry((int(d.shape[2]), int(d.shape[3])), image_size)
    if geo.resized_hw != geo.orig_hw:
        d = F.interpolate(d, size=geo.resized_hw, mode="nearest-exact")
    out = torch.zeros(1, 1, image_size, image_size)
    out[..., : geo.resized_hw[0], : geo.resized_hw[1]] = d
    return out


def to_input_coords(points: np.ndarray, geo: InputGeometry) -> np.ndarray:
    """Map points float[..., 2] (x, y) in original pixels to model-input pixels."""
    pts = np.asarray(points, dtype=np.float64).copy()
    pts[..., 0] = (pts[..., 0] + 0.5) * (geo.resized_hw[1] / geo.orig_hw[1]) - 0.5
    pts[..., 1] = (pts[..., 1] + 0.5) * (geo.resized_hw[0] / geo.orig_hw[0]) - 0.5
    return pts


def to_input_boxes(boxes: np.ndarray, geo: InputGeometry) -> np.ndarray:
    """Map boxes float[..., 4] XYXY in original pixels to model-input pixels."""
    b = np.asarray(boxes, dtype=np.float64)
    return to_input_coords(b.reshape(*b.shape[:-1], 2, 2), geo).reshape(b.shape)


def upscale_logits(low_res: torch.Tensor, geo: InputGeometry) -> torch.Tensor:
    """Low-res mask logits float[..., h, w] -> logits at the original resolution float[..., H, W].

    Upsamples to the padded input size, crops the padding, resizes to the original size (as SAM does); for a
    `square` geometry, resizes straight to the original size (as SAM 2 does).
    """
    lead = low_res.shape[:-2]
    x = low_res.reshape(-1, 1, *low_res.shape[-2:]).float()
    if geo.square:
        return F.interpolate(x, size=geo.orig_hw, mode="bilinear", align_corners=False).reshape(*lead, *geo.orig_hw)
    x = F.interpolate(x, size=(geo.image_size, geo.image_size), mode="bilinear", align_corners=False)
    x = x[..., : geo.resized_hw[0], : geo.resized_hw[1]]
    x = F.interpolate(x, size=geo.orig_hw, mode="bilinear", align_corners=False)
    return x.reshape(*lead, *geo.orig_hw)
