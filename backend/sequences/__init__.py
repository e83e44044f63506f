"""Mask propagation through a sequence or recording, with any SAM-family model; J&F against ground truth."""

from backend.sequences.carry import FlowConfig, backward_flow, carry_mask, mask_prompt, mask_to_logits
from backend.sequences.clips import dataset_sequences, sequence_key
from backend.sequences.jf import ObjectScore, SequenceScore, jf_object, jf_sequence
from backend.sequences.propagate import STATES, FrameMask, PropagationConfig, Track, propagate

__all__ = ["FlowConfig", "backward_flow", "carry_mask", "mask_prompt", "mask_to_logits", "dataset_sequences",
           "sequence_key", "ObjectScore", "SequenceScore", "jf_object", "jf_sequence", "STATES", "FrameMask",
           "PropagationConfig", "Track", "propagate"]
