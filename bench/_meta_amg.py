"""Meta's own automatic mask generator, runnable here for comparison (the parity test and bench_everything).

segment-anything (a dev dependency) imports torchvision for `batched_nms` / `box_area` and for the PIL resize of its
`set_image`; torchvision is not installed (its PyPI build needs CUDA torch). `import_meta_amg(nms)` registers a
stand-in module with the given NMS, and `meta_generator` hands Meta's predictor our cached embedding instead of
resizing the image itself, so what runs is Meta's code for everything after the encoder.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import Any

import torch

__all__ = ["import_meta_modeling", "import_meta_amg", "meta_generator", "meta_decoder_like", "load_decoder_into_meta"]


def import_meta_modeling():
    """Meta's `segment_anything.modeling`, imported without the package's __init__ (which needs torchvision)."""
    if "segment_anything.modeling" in sys.modules:
        return sys.modules["segment_anything.modeling"]
    spec = importlib.util.find_spec("segment_anything")
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError("segment-anything (Meta's SAM code, a dev dependency) is not installed")
    if "segment_anything" not in sys.modules:
        pkg = types.ModuleType("segment_anything")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["segment_anything"] = pkg
    return importlib.import_module("segment_anything.modeling")


def _box_area(b: torch.Tensor) -> torch.Tensor:
    return (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])


def import_meta_amg(nms):
    """Meta's `segment_anything.automatic_mask_generator`, with `nms(boxes, scores, idxs, iou_threshold) -> kept
    indices` standing in for torchvision's `batched_nms` (when torchvision is absent)."""
    import_meta_modeling()
    if "torchvision" not in sys.modules:
        tv = types.ModuleType("torchvision")
        ops, boxes = types.ModuleType("torchvision.ops"), types.ModuleType("torchvision.ops.boxes")
        boxes.batched_nms, boxes.box_area = nms, _box_area
        tf, fn = types.ModuleType("torchvision.transforms"), types.ModuleType("torchvision.transforms.functional")
        fn.resize = fn.to_pil_image = None  # never called: meta_generator replaces set_image
        tv.ops, ops.boxes, tv.transforms, tf.functional = ops, boxes, tf, fn
        sys.modules.update({"torchvision": tv, "torchvision.ops": ops, "torchvision.ops.boxes": boxes,
                            "torchvision.transforms": tf, "torchvision.transforms.functional": fn})
    return importlib.import_module("segment_anything.automatic_mask_generator")


def meta_generator(meta_amg, meta_sam, predictor: Any, cfg: Any):
    """Meta's `SamAutomaticMaskGenerator` with `cfg`'s parameters whose `set_image` takes `predictor`'s cached
    embedding (so both generators decode the same embedding)."""
    gen = meta_amg.SamAutomaticMaskGenerator(meta_sam, output_mode="binary_mask", **cfg.to_dict())
    geo = predictor.geometry

    def set_image(image, image_format="RGB"):  # the embedding our predictor cached, in Meta's predictor
        p = gen.predictor
        p.reset_image()
        p.original_size, p.input_size = tuple(image.shape[:2]), tuple(geo.resized_hw)
        p.features, p.is_image_set = predictor.image_embedding.float(), True
    gen.predictor.set_image = set_image
    return gen


def meta_decoder_like(sam_config, seed=0):
    """Meta's `Sam` whose prompt encoder and mask decoder have a transformers SamModel's sizes (a 1-block encoder
    stands in: its features are replaced by the cached embedding)."""
    from functools import partial

    m = import_meta_modeling()
    pe, md, vc = sam_config.prompt_encoder_config, sam_config.mask_decoder_config, sam_config.vision_config
    grid = vc.image_size // vc.patch_size
    torch.manual_seed(seed)
    return m.Sam(
        image_encoder=m.ImageEncoderViT(depth=1, embed_dim=16, img_size=vc.image_size, patch_size=vc.patch_size,
                                        num_heads=1, out_chans=vc.output_channels,
                                        norm_layer=partial(torch.nn.LayerNorm, eps=1e-6)),
        prompt_encoder=m.PromptEncoder(embed_dim=pe.hidden_size, image_embedding_size=(grid, grid),
                                       input_image_size=(vc.image_size, vc.image_size),
                                       mask_in_chans=pe.mask_input_channels),
        mask_decoder=m.MaskDecoder(num_multimask_outputs=3, transformer=m.TwoWayTransformer(
            depth=md.num_hidden_layers, embedding_dim=md.hidden_size, mlp_dim=md.mlp_dim,
            num_heads=md.num_attention_heads), transformer_dim=md.hidden_size, iou_head_depth=md.iou_head_depth,
            iou_head_hidden_dim=md.iou_head_hidden_dim),
    ).eval()


def load_decoder_into_meta(meta_sam, hf_model):
    """Copy a transformers SamModel's prompt encoder and mask decoder into Meta's `Sam` (the key map is read off
    `convert_meta_state_dict` applied to Meta's own state dict: the same tensor under both names)."""
    from backend.models.meta_convert import convert_meta_state_dict

    meta = meta_sam.state_dict()
    conv = convert_meta_state_dict(meta)
    by_ptr = {v.data_ptr(): k for k, v in meta.items()}
    hf = hf_model.state_dict()
    new = dict(meta)
    n = 0
    for hf_key, t in conv.items():
        mk = by_ptr.get(t.data_ptr())
        if mk is None or mk.startswith("image_encoder") or hf_key not in hf:
            continue
        assert hf[hf_key].shape == meta[mk].shape, hf_key
        new[mk] = hf[hf_key].detach().clone()
        n += 1
    meta_sam.load_state_dict(new)
    return n
