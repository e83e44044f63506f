"""Absurd declared sizes are refused before anything is allocated (issue 35, item 5): an HF folder whose
config.json claims hidden_size 10^6, a PEFT adapter claiming r = 10^7 (or more than its weights hold)."""

from __future__ import annotations

import json
import resource
import shutil

import pytest
from transformers import SamModel

from backend.errors import CheckpointError
from backend.models.confine import SHIPPED_WEIGHTS
from backend.models.loading import load_checkpoint
from backend.models.meta_convert import convert_meta_state_dict, infer_architecture
from tests.helpers import random_sam_tiny


@pytest.fixture(scope="module")
def hf_dir(tmp_path_factory, meta_sam):
    ref = SamModel(infer_architecture(convert_meta_state_dict(meta_sam.state_dict())).config)
    path = tmp_path_factory.mktemp("hf") / "sam"
    ref.save_pretrained(path)
    return path


def _edit(src, dst, name, change):
    shutil.copytree(src, dst)
    d = json.loads((dst / name).read_text())
    change(d)
    (dst / name).write_text(json.dumps(d))
    return dst


@pytest.mark.parametrize("change, match", [
    (lambda d: d["vision_config"].update(hidden_size=10**6), "parameters|does not match"),
    (lambda d: d["vision_config"].update(num_hidden_layers=d["vision_config"]["num_hidden_layers"] + 1),
     "does not match"),
    (lambda d: d["mask_decoder_config"].update(hidden_size=512), "does not match"),
])
def test_an_hf_config_larger_than_its_weights_is_refused_before_allocating(hf_dir, tmp_path, change, match):
    path = _edit(hf_dir, tmp_path / "bad", "config.json", change)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(path)
    grew = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak
    assert grew < 2 * 2**20  # built on the meta device: the peak memory did not take the 12 GB allocation first
    load_checkpoint(hf_dir)  # the untouched folder still loads


@pytest.mark.parametrize("r, match", [(10**7, "integers in"), (2000, "weights hold rank 8"), ("8", "integers in")])
def test_an_adapter_declaring_absurd_ranks_is_refused_before_peft_allocates(tmp_path, r, match):
    path = _edit(SHIPPED_WEIGHTS / "adapters" / "lora" / "adapter", tmp_path / "lora", "adapter_config.json",
                 lambda d: d.update(r=r))
    handle = random_sam_tiny(0)
    with pytest.raises(CheckpointError, match=match):
        handle.load_adapter(path)
    assert handle.adapters == [] or not handle.adapters
    handle.load_adapter(SHIPPED_WEIGHTS / "adapters" / "lora" / "adapter", name="lora")  # the shipped one loads
